/* Backward pass and step model of host_tools.ddp in C (loaded by host_tools/ddp_native.py).
 *
 * The same algorithm as the numpy path of host_tools/ddp_backward.py, node by node:
 *   Vx' = Vx + Vxx gap_k,  Qx = Lx + A'Vx',  Qu = lu + B'Vx',
 *   Qxx = Lxx + A'Vxx A,  Quu = luu + B'Vxx B,  Qux = lux + B'Vxx A,
 *   gains from H = Quu + reg I (box-QP by face enumeration when the feed-forward leaves the
 *   box, clamped inputs without feedback), value from the unregularised Quu.
 * Arrays are C-contiguous doubles indexed by node. Inputs up to MAXU, any state size.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MAXU 3

/* Cholesky of the n x n (n <= MAXU) matrix M (row stride ld) restricted to idx; 0 if not PD. */
static int chol(const double *M, int ld, const int *idx, int n, double L[MAXU][MAXU]) {
    for (int i = 0; i < n; i++) {
        for (int j = 0; j <= i; j++) {
            double s = M[idx[i] * ld + idx[j]];
            for (int k = 0; k < j; k++) s -= L[i][k] * L[j][k];
            if (i == j) {
                if (!(s > 0.0)) return 0;
                L[i][i] = sqrt(s);
            } else {
                L[i][j] = s / L[j][j];
            }
        }
    }
    return 1;
}

/* Solve L L' x = r in place. */
static void chol_solve(double L[MAXU][MAXU], int n, double *r) {
    for (int i = 0; i < n; i++) {
        double s = r[i];
        for (int k = 0; k < i; k++) s -= L[i][k] * r[k];
        r[i] = s / L[i][i];
    }
    for (int i = n - 1; i >= 0; i--) {
        double s = r[i];
        for (int k = i + 1; k < n; k++) s -= L[k][i] * r[k];
        r[i] = s / L[i][i];
    }
}

/* Faces of the nu-box in the order of the numpy path: codes 0 free / 1 lower / 2 upper,
 * fewest clamped first, lexicographic within a count. */
static int n_faces(int nu) { int n = 1; for (int i = 0; i < nu; i++) n *= 3; return n; }

static void face_codes(int nu, int index, int *codes) {
    /* index-th face in the sorted order */
    int total = n_faces(nu), seen = 0;
    for (int c = 0; c <= nu; c++) {
        for (int f = 0; f < total; f++) {
            int v = f, cnt = 0, tmp[MAXU];
            for (int i = nu - 1; i >= 0; i--) { tmp[i] = v % 3; v /= 3; cnt += tmp[i] != 0; }
            if (cnt != c) continue;
            if (seen++ == index) { memcpy(codes, tmp, sizeof(int) * nu); return; }
        }
    }
}

/* Minimise 1/2 x'Hx + g'x on the box [lo, hi] by checking faces; H is nu x nu (stride nu).
 * `first` is the face tried first. Returns 1 and x, codes on success, 0 if no face passes. */
static int box_faces(const double *H, const double *g, const double *lo, const double *hi, int nu,
                     const int *first, double *x, int *codes) {
    double gmax = 0.0;
    for (int i = 0; i < nu; i++) gmax = fmax(gmax, fabs(g[i]));
    double tol = 1e-10 * (1.0 + gmax);
    int nf = n_faces(nu);
    for (int t = -1; t < nf; t++) {
        int face[MAXU], fr[MAXU], nfr = 0, ok = 1;
        if (t < 0) memcpy(face, first, sizeof(int) * nu); else face_codes(nu, t, face);
        for (int i = 0; i < nu; i++) {
            if (face[i] == 0) { fr[nfr++] = i; x[i] = 0.0; }
            else { x[i] = face[i] == 1 ? lo[i] : hi[i]; if (!isfinite(x[i])) ok = 0; }
        }
        if (!ok) continue;
        double r[MAXU], L[MAXU][MAXU];
        for (int a = 0; a < nfr; a++) {
            int i = fr[a];
            double s = g[i];
            for (int j = 0; j < nu; j++) if (face[j]) s += H[i * nu + j] * x[j];
            r[a] = -s;
        }
        if (nfr && !chol(H, nu, fr, nfr, L)) continue;
        if (nfr) chol_solve(L, nfr, r);
        for (int a = 0; a < nfr; a++) {
            x[fr[a]] = r[a];
            if (!(lo[fr[a]] <= r[a] && r[a] <= hi[fr[a]])) ok = 0;
        }
        if (!ok) continue;
        for (int i = 0; i < nu && ok; i++) {
            if (!face[i]) continue;
            double gr = g[i];
            for (int j = 0; j < nu; j++) gr += H[i * nu + j] * x[j];
            if (face[i] == 1 ? gr < -tol : gr > tol) ok = 0;
        }
        if (ok) { memcpy(codes, face, sizeof(int) * nu); return 1; }
    }
    return 0;
}

/* The sweep of ddp_backward; act: ndx ints of workspace. */
static int ddp_sweep(int N, int ndx, int nu,
                     const double *A, const double *B, const double *gaps,
                     const double *Lx, const double *Lxx, const double *lu, const double *luu,
                     const double *lux, double reg, const double *lo, const double *hi,
                     double *kff, double *K, double *Qu_out, double *ws, int *act) {
    const int n2 = ndx * ndx;
    double *Vxx = ws, *VA = ws + n2, *Qxx = ws + 2 * n2, *VB = ws + 3 * n2;
    double *Vx = ws + 3 * n2 + ndx * nu, *vp = Vx + ndx, *Qx = vp + ndx, *Qux = Qx + ndx;
    double Quu[MAXU * MAXU], H[MAXU * MAXU], Qu[MAXU], k[MAXU], L[MAXU][MAXU];
    int all[MAXU] = {0, 1, 2};
    memcpy(Vxx, Lxx + (size_t)N * n2, sizeof(double) * n2);
    memcpy(Vx, Lx + (size_t)N * ndx, sizeof(double) * ndx);
    for (int n = N - 1; n >= 0; n--) {
        const double *An = A + (size_t)n * n2, *Bn = B + (size_t)n * ndx * nu;
        const double *gp = gaps + (size_t)n * ndx;
        /* rows of the value function that are not all zero (a state without cost, e.g. a
         * position nothing depends on, keeps a zero row and column: skip it) */
        int nact = 0;
        for (int i = 0; i < ndx; i++) {
            const double *row = Vxx + i * ndx;
            int nonzero = Vx[i] != 0.0;
            for (int j = 0; j < ndx && !nonzero; j++) nonzero = row[j] != 0.0;
            if (nonzero) act[nact++] = i;
        }
        /* vp = Vx + Vxx gap, VA = Vxx A, VB = Vxx B on the active rows (Vxx is symmetric, so
         * its inactive columns are zero too) */
        for (int a = 0; a < nact; a++) {
            int i = act[a];
            const double *row = Vxx + i * ndx;
            double s = Vx[i];
            double *va = VA + i * ndx, *vb = VB + i * nu;
            for (int j = 0; j < ndx; j++) { s += row[j] * gp[j]; va[j] = 0.0; }
            for (int j = 0; j < nu; j++) vb[j] = 0.0;
            vp[i] = s;
            for (int c = 0; c < nact; c++) {
                int m = act[c];
                double v = row[m];
                const double *am = An + m * ndx, *bm = Bn + m * nu;
                for (int j = 0; j < ndx; j++) va[j] += v * am[j];
                for (int j = 0; j < nu; j++) vb[j] += v * bm[j];
            }
        }
        /* Qxx = Lxx + A' VA, Qx = Lx + A' vp */
        const double *Lxxn = Lxx + (size_t)n * n2, *Lxn = Lx + (size_t)n * ndx;
        memcpy(Qxx, Lxxn, sizeof(double) * n2);
        memcpy(Qx, Lxn, sizeof(double) * ndx);
        for (int c = 0; c < nact; c++) {
            int m = act[c];
            const double *am = An + m * ndx, *va = VA + m * ndx;
            double pm = vp[m];
            for (int i = 0; i < ndx; i++) {
                double a = am[i];
                if (a == 0.0) continue;
                double *q = Qxx + i * ndx;
                for (int j = 0; j < ndx; j++) q[j] += a * va[j];
                Qx[i] += a * pm;
            }
        }
        /* Quu = luu + B' VB, Qux = lux + B' VA, Qu = lu + B' vp */
        for (int a = 0; a < nu; a++) {
            Qu[a] = lu[(size_t)n * nu + a];
            for (int b = 0; b < nu; b++) Quu[a * nu + b] = luu[(size_t)n * nu * nu + a * nu + b];
            memcpy(Qux + a * ndx, lux + (size_t)n * nu * ndx + a * ndx, sizeof(double) * ndx);
        }
        for (int c = 0; c < nact; c++) {
            int m = act[c];
            const double *bm = Bn + m * nu, *va = VA + m * ndx, *vb = VB + m * nu;
            for (int a = 0; a < nu; a++) {
                double bv = bm[a];
                if (bv == 0.0) continue;
                Qu[a] += bv * vp[m];
                for (int b = 0; b < nu; b++) Quu[a * nu + b] += bv * vb[b];
                double *qa = Qux + a * ndx;
                for (int j = 0; j < ndx; j++) qa[j] += bv * va[j];
            }
        }
        for (int a = 0; a < nu * nu; a++) H[a] = Quu[a];
        for (int a = 0; a < nu; a++) H[a * nu + a] += reg;
        if (!chol(H, nu, all, nu, L)) return -1 - n;
        for (int a = 0; a < nu; a++) k[a] = -Qu[a];
        chol_solve(L, nu, k);
        double *Kn = K + (size_t)n * nu * ndx;
        int free_[MAXU], nfree = nu, clamp = 0;
        for (int a = 0; a < nu; a++) free_[a] = 1;
        if (lo) {
            const double *l = lo + (size_t)n * nu, *h = hi + (size_t)n * nu;
            int first[MAXU];
            for (int a = 0; a < nu; a++) {
                first[a] = k[a] < l[a] ? 1 : k[a] > h[a] ? 2 : 0;
                clamp |= first[a] != 0;
            }
            if (clamp) {
                int codes[MAXU];
                if (!box_faces(H, Qu, l, h, nu, first, k, codes)) return -1000000 - n;
                nfree = 0;
                for (int a = 0; a < nu; a++) { free_[a] = codes[a] == 0; nfree += free_[a]; }
            }
        }
        /* feedback rows: -H_ff^-1 Qux_f for the free inputs, zero for the clamped */
        memset(Kn, 0, sizeof(double) * nu * ndx);
        if (nfree) {
            int fr[MAXU], c = 0;
            for (int a = 0; a < nu; a++) if (free_[a]) fr[c++] = a;
            if (clamp && !chol(H, nu, fr, nfree, L)) return -1 - n;
            for (int j = 0; j < ndx; j++) {
                double r[MAXU];
                for (int a = 0; a < nfree; a++) r[a] = -Qux[fr[a] * ndx + j];
                chol_solve(L, nfree, r);
                for (int a = 0; a < nfree; a++) Kn[fr[a] * ndx + j] = r[a];
            }
        }
        for (int a = 0; a < nu; a++) { kff[(size_t)n * nu + a] = k[a]; Qu_out[(size_t)n * nu + a] = Qu[a]; }
        /* Vxx = Qxx + K'Quu K + K'Qux + Qux'K,  Vx = Qx + K'Quu k + K'Qu + Qux'k */
        for (int a = 0; a < nu; a++) {
            /* W_a = (Quu K)_a + Qux_a  (row a, length ndx); w_a = (Quu k)_a + Qu_a */
            double *wa = VB; /* reuse as scratch: ndx doubles needed */
            for (int j = 0; j < ndx; j++) {
                double s = Qux[a * ndx + j];
                for (int b = 0; b < nu; b++) s += Quu[a * nu + b] * Kn[b * ndx + j];
                wa[j] = s;
            }
            double w = Qu[a];
            for (int b = 0; b < nu; b++) w += Quu[a * nu + b] * k[b];
            const double *ka = Kn + a * ndx, *qa = Qux + a * ndx;
            for (int i = 0; i < ndx; i++) {
                double kai = ka[i], qai = qa[i];
                double *q = Qxx + i * ndx;
                for (int j = 0; j < ndx; j++) q[j] += kai * wa[j] + qai * ka[j];
                Qx[i] += kai * w + qai * k[a];
            }
        }
        for (int i = 0; i < ndx; i++) {
            Vx[i] = Qx[i];
            for (int j = 0; j <= i; j++) {
                double s = 0.5 * (Qxx[i * ndx + j] + Qxx[j * ndx + i]);
                Vxx[i * ndx + j] = s;
                Vxx[j * ndx + i] = s;
            }
        }
    }
    return 0;
}

/* Returns 0 on success, -1 - k if H is not positive definite at node k, -1000000 - k if the
 * box-QP found no face at node k (the caller falls back to the numpy path).
 * ws: workspace of at least 4 ndx^2 + 4 ndx + 2 nu ndx doubles. */
int ddp_backward(int N, int ndx, int nu,
                 const double *A, const double *B, const double *gaps,
                 const double *Lx, const double *Lxx, const double *lu, const double *luu,
                 const double *lux, double reg, const double *lo, const double *hi,
                 double *kff, double *K, double *Qu_out, double *ws) {
    if (nu > MAXU || nu < 1) return -2000000;
    int *act = (int *)malloc(sizeof(int) * (size_t)ndx);
    if (!act) return -3000000;
    int status = ddp_sweep(N, ndx, nu, A, B, gaps, Lx, Lxx, lu, luu, lux, reg, lo, hi, kff, K, Qu_out, ws, act);
    free(act);
    return status;
}

/* dJ(alpha) = alpha d1 + alpha^2 d2 / 2 along the full step; out = {d1, d2}. ws: 2 ndx + nu. */
void ddp_step_model(int N, int ndx, int nu,
                    const double *A, const double *B, const double *gaps,
                    const double *Lx, const double *Lxx, const double *lu, const double *luu,
                    const double *lux, const double *kff, const double *K, double *out, double *ws) {
    double *dx = ws, *dxn = ws + ndx, *du = ws + 2 * ndx;
    const int n2 = ndx * ndx;
    double d1 = 0.0, d2 = 0.0;
    memset(dx, 0, sizeof(double) * ndx);
    for (int n = 0; n < N; n++) {
        const double *Kn = K + (size_t)n * nu * ndx, *An = A + (size_t)n * n2;
        const double *Bn = B + (size_t)n * ndx * nu, *Lxxn = Lxx + (size_t)n * n2;
        for (int a = 0; a < nu; a++) {
            double s = kff[(size_t)n * nu + a];
            for (int j = 0; j < ndx; j++) s += Kn[a * ndx + j] * dx[j];
            du[a] = s;
        }
        for (int i = 0; i < ndx; i++) {
            double s = 0.0;
            const double *row = Lxxn + i * ndx;
            for (int j = 0; j < ndx; j++) s += row[j] * dx[j];
            d2 += dx[i] * s;
            d1 += Lx[(size_t)n * ndx + i] * dx[i];
        }
        for (int a = 0; a < nu; a++) {
            d1 += lu[(size_t)n * nu + a] * du[a];
            double s = 0.0, t = 0.0;
            for (int j = 0; j < ndx; j++) s += lux[(size_t)n * nu * ndx + a * ndx + j] * dx[j];
            for (int b = 0; b < nu; b++) t += luu[(size_t)n * nu * nu + a * nu + b] * du[b];
            d2 += du[a] * (2.0 * s + t);
        }
        for (int i = 0; i < ndx; i++) {
            double s = gaps[(size_t)n * ndx + i];
            const double *row = An + i * ndx;
            for (int j = 0; j < ndx; j++) s += row[j] * dx[j];
            for (int a = 0; a < nu; a++) s += Bn[i * nu + a] * du[a];
            dxn[i] = s;
        }
        memcpy(dx, dxn, sizeof(double) * ndx);
    }
    const double *LxxN = Lxx + (size_t)N * n2;
    for (int i = 0; i < ndx; i++) {
        double s = 0.0;
        for (int j = 0; j < ndx; j++) s += LxxN[i * ndx + j] * dx[j];
        d2 += dx[i] * s;
        d1 += Lx[(size_t)N * ndx + i] * dx[i];
    }
    out[0] = d1;
    out[1] = d2;
}
