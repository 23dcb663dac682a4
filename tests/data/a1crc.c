/* a1crc.c - Unitree A1 LOWLEVEL wire frames (unitree_legged_sdk v3.2/v3.3.x): packer + CRC.
 * gcc -O2 -Wall -Wextra -o a1crc a1crc.c ; ./a1crc [--hex]                          */
#include <stdint.h>
#include <stdio.h>
#include <string.h>
enum { CMD_LEN = 610, STATE_LEN = 771 };           /* wire sizes (structs are 730 / 891) */

uint32_t crc32_core(const uint32_t *p, uint32_t len) /* = SDK UNITREE_LEGGED_SDK::crc32 */
{
    uint32_t crc = 0xFFFFFFFFu;
    for (uint32_t i = 0; i < len; i++)
        for (uint32_t xbit = 1u << 31; xbit; xbit >>= 1) {
            if (crc & 0x80000000u) crc = (crc << 1) ^ 0x04C11DB7u; else crc <<= 1;
            if (p[i] & xbit) crc ^= 0x04C11DB7u;
        }
    return crc;
}
static uint32_t get32(const uint8_t *p) { return p[0] | p[1] << 8 | p[2] << 16 | (uint32_t)p[3] << 24; }
static void put32(uint8_t *p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = v >> 8 * i; }
static void put16(uint8_t *p, uint16_t v) { p[0] = v; p[1] = v >> 8; }
static void putf(uint8_t *p, float f) { uint32_t u; memcpy(&u, &f, 4); put32(p, u); }
static void putfx(uint8_t *p, float v, float s) { put16(p, (uint16_t)(int32_t)(v * s)); } /* trunc */
static uint32_t wire_crc(const uint8_t *b, int len) /* words 0..len/4-2, little-endian */
{
    uint32_t w[192]; int n = len / 4 - 1;
    for (int i = 0; i < n; i++) w[i] = get32(b + 4 * i);
    return crc32_core(w, n);
}
typedef struct { uint8_t mode; float q, dq, tau, Kp, Kd; } Mc;              /* reserve = 0 */
typedef struct { uint8_t mode; float q, dq, tauEst; int8_t temp; } Ms;     /* others = 0 */

static void pack_cmd(uint8_t *o, const Mc m[20])   /* levelFlag 0xFF, other header/LED/remote 0 */
{
    memset(o, 0, CMD_LEN); o[0] = 0xFF;
    for (int i = 0; i < 20; i++) {
        uint8_t *p = o + 10 + 27 * i;
        p[0] = m[i].mode; putf(p + 1, m[i].q); putf(p + 5, m[i].dq);
        putfx(p + 9, m[i].tau, 256); putfx(p + 11, m[i].Kp, 32); putfx(p + 13, m[i].Kd, 16);
    }
    put32(o + 606, wire_crc(o, CMD_LEN));
}
static void pack_state(uint8_t *o, const Ms m[20], const float imu13[13], int8_t imuT,
                       const int16_t ff[4], const int16_t ffe[4], uint32_t tick)
{
    memset(o, 0, STATE_LEN); o[0] = 0xFF;
    for (int i = 0; i < 13; i++) putf(o + 10 + 4 * i, imu13[i]); /* quat[4] gyro[3] acc[3] rpy[3] */
    o[62] = imuT;
    for (int i = 0; i < 20; i++) {
        uint8_t *p = o + 63 + 32 * i;
        p[0] = m[i].mode; putf(p + 1, m[i].q); putf(p + 5, m[i].dq);
        putfx(p + 11, m[i].tauEst, 256); putf(p + 13, m[i].q); p[23] = m[i].temp; /* q_raw = q */
    }
    for (int i = 0; i < 4; i++) { put16(o + 703 + 2 * i, ff[i]); put16(o + 711 + 2 * i, ffe[i]); }
    put32(o + 719, tick);
    put32(o + 767, wire_crc(o, STATE_LEN));
}
static void dump(const char *tag, const uint8_t *b, int n, int hex, int m0, int ml)
{   /* --hex: whole frame; else CRC + the bytes of motor 0 */
    if (hex) printf("%s ", tag); else printf("%s len=%d crc=0x%08x motor0=", tag, n, get32(b + n - 4));
    for (int i = hex ? 0 : m0; i < (hex ? n : m0 + ml); i++) printf("%02x", b[i]);
    printf("\n");
}
int main(int argc, char **argv)
{
    int hex = argc > 1 && !strcmp(argv[1], "--hex");
    static const float POSE[12] = {-0.1f, 0.8f, -1.5f, 0.1f, 0.8f, -1.5f, -0.1f, 1.0f, -1.8f, 0.1f, 1.0f, -1.8f};
    Mc m[20]; Ms s[20]; uint8_t c[CMD_LEN], st[STATE_LEN];
    memset(m, 0, sizeof m);                                           /* EX1 */
    for (int i = 0; i < 12; i++) { m[i].mode = 0x0A; m[i].Kp = 20; m[i].Kd = 0.5f; }
    pack_cmd(c, m); dump("EX1", c, CMD_LEN, hex, 10, 27);
    for (int i = 0; i < 20; i++) m[i] = (Mc){0x0A, 2.146E+9f, 16000.0f, 0, 0, 0}; /* EX2 = InitCmdData */
    pack_cmd(c, m); dump("EX2", c, CMD_LEN, hex, 10, 27);
    for (int i = 0; i < 12; i++) { m[i].q = POSE[i]; m[i].dq = 0; m[i].Kp = 60; m[i].Kd = 3; } /* EX3 */
    m[0].tau = -0.65f; m[3].tau = 0.65f; m[6].tau = -0.65f; m[9].tau = 0.65f;
    pack_cmd(c, m); dump("EX3", c, CMD_LEN, hex, 10, 27);
    memset(s, 0, sizeof s);                                           /* EX4: robot -> client */
    static const float TAU[12] = {-0.65f, 2, -5.5f, 0.65f, 2, -5.5f, -0.65f, 2, -5.5f, 0.65f, 2, -5.5f};
    for (int i = 0; i < 12; i++) s[i] = (Ms){0x0A, POSE[i], 0, TAU[i], 40};
    const float imu[13] = {1, 0, 0, 0, 0.01f, -0.02f, 0.005f, 0.1f, -0.05f, 9.81f, 0, 0, 0};
    const int16_t ff[4] = {180, 175, 210, 205}, ffe[4] = {11, 12, 13, 14};
    pack_state(st, s, imu, 35, ff, ffe, 1000000u); dump("EX4", st, STATE_LEN, hex, 63, 32);
    if (hex) return 0;
    st[765] ^= 1; printf("EX4 byte 765 flipped: crc still %s\n", wire_crc(st, STATE_LEN) == get32(st + 767) ? "OK" : "bad");
    st[100] ^= 1; printf("EX4 byte 100 flipped: crc %s\n", wire_crc(st, STATE_LEN) == get32(st + 767) ? "OK" : "bad");
    uint32_t zero = 0; printf("crc32_core({0},1)=0x%08x\n", crc32_core(&zero, 1));
    return 0;
}
