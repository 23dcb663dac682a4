/* Packs LowCmd frames with the appendix program's pack_cmd (tests/data/a1crc.c, included so its
 * static functions are reachable): stdin has one command per line, 12 x (mode q dq tau Kp Kd) as
 * C hex floats (mode as an integer); slots 12-19 are InitCmdData; stdout has each frame in hex. */
#define main a1crc_main
#include "a1crc.c"
#undef main
#include <stdlib.h>

int main(void)
{
    Mc m[20];
    uint8_t c[CMD_LEN];
    for (;;) {
        for (int i = 0; i < 20; i++) m[i] = (Mc){0x0A, 2.146E+9f, 16000.0f, 0, 0, 0};
        for (int i = 0; i < 12; i++) {
            unsigned mode;
            if (scanf("%u %a %a %a %a %a", &mode, &m[i].q, &m[i].dq, &m[i].tau, &m[i].Kp, &m[i].Kd) != 6)
                return 0;
            m[i].mode = (uint8_t)mode;
        }
        pack_cmd(c, m);
        for (int i = 0; i < CMD_LEN; i++) printf("%02x", c[i]);
        printf("\n");
        fflush(stdout);
    }
}
