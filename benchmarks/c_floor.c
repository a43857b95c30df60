/* Hand-written C floors of ftoc's Section IV loop (benchmarks/bench_c_floor.py builds this
 * file with gcc and checks its output against ftoc's).
 *
 * The same algorithm as ftoc's continuous-timing RK4 loop (src/ftoc/engines/native.py and
 * stage.py) for the 3-DOF arm (closed form, point masses), friction, the end-effector force,
 * the efficiency fault and the saturation, with
 *   - bc_run:       the backstepping baseline (full state);
 *   - proposed_run: the proposed output-feedback law, eqs. (33)-(34), on the NESO, eq. (17).
 * Each floating-point expression is written in the order of ftoc's kernel, so that the two
 * agree to the last bit when both call the same libm (sin, cos, exp, log, tanh, pow).
 *
 * What the floor leaves out, because it does not change its output here: the measurement
 * noise (zero in this scenario), the third derivative of the reference (no law reads it),
 * the ideal actuator's identity map (volts = usat / 1 and tau = 1 * clip(volts, inf) are
 * usat to the bit), the funnel in BC's stages (BC does not read it: the bounds are evaluated
 * once per step, for the statistics), the guard counters and every statistic but the ones
 * it returns: per joint the sum of e^2 over the RMS window, the steps outside the bounds,
 * the largest |e| and e / bound.  It checks the state for non-finite values once per step.
 *
 * Parameters come from ftoc's own packed vectors (its Layouts), with their block offsets
 * given as macros by the benchmark (-D...), so that the floor runs exactly ftoc's numbers.
 */
#include <math.h>
#include <string.h>

#define N 3

#ifndef REF_OFF
#error "the block offsets are given by bench_c_floor.py"
#endif

typedef struct {
    const double *ref_fp;   /* ftoc.reference.SINES_PARAMS, one term per joint */
    const double *fun_fp;   /* ftoc.funnel.FUNNEL_PARAMS */
    const double *nom_fp;   /* ftoc.robots.elbow.arm3_constants: a b c g2 g3 l1 l2 l3 */
    const double *true_fp;
    const double *plant_p;  /* ftoc.plant.PLANT_PARAMS */
    const double *ctrl_p;   /* BC_PARAMS or FBCST_PARAMS */
    const double *obs_p;    /* NESO_PARAMS */
    double force_t;         /* one switch time and its force (N) */
    double force_v[3];
} Model;

/* ---------------------------------------------------------------- exogenous signals */
static void reference(const double *fp, double t, double ref[3][N]) {
    for (int i = 0; i < N; i++) {
        double x0 = fp[REF_OFF * N + i], x1 = 0.0, x2 = 0.0;
        double A = fp[REF_NB * N + (REF_AMP * N + i)];
        double w = fp[REF_NB * N + (REF_OMEGA * N + i)];
        double ph = fp[REF_NB * N + (REF_PHASE * N + i)];
        double s = sin(w * t + ph), c = cos(w * t + ph);
        x0 += A * s;
        x1 += A * w * c;
        x2 -= A * w * w * s;
        ref[0][i] = x0;
        ref[1][i] = x1;
        ref[2][i] = x2;
    }
}

static void funnel(const double *fp, double t, double bnd[6][N]) {
    double lam_last = NAN, decay = 0.0;
    for (int side = 0; side < 2; side++) {
        double sgn = side == 0 ? -1.0 : 1.0;
        int b_r0 = side == 0 ? FUN_R0L : FUN_R0U;
        int b_ri = side == 0 ? FUN_RIL : FUN_RIU;
        int b_lam = side == 0 ? FUN_RATEL : FUN_RATEU;
        for (int i = 0; i < N; i++) {
            double r0 = fp[b_r0 * N + i], ri = fp[b_ri * N + i], lam = fp[b_lam * N + i];
            if (lam != lam_last) {
                decay = exp(-lam * t);
                lam_last = lam;
            }
            double ex = (r0 - ri) * decay;
            bnd[3 * side][i] = sgn * (ex + ri);
            bnd[3 * side + 1][i] = -sgn * lam * ex;
            bnd[3 * side + 2][i] = sgn * lam * lam * ex;
        }
    }
}

/* ---------------------------------------------------------------- the arm, eq. (1) */
static void arm3_mcg(const double *fp, double c2, double s2, double c3, double s3,
                     double c23, double s23, const double *qd, double M[N][N],
                     double C[N][N], double G[N]) {
    double a = fp[0], b = fp[1], c = fp[2];
    M[0][0] = a * c2 * c2 + 2.0 * b * c2 * c23 + c * c23 * c23;
    M[0][1] = M[0][2] = M[1][0] = M[2][0] = 0.0;
    M[1][1] = a + c + 2.0 * b * c3;
    M[1][2] = c + b * c3;
    M[2][1] = M[1][2];
    M[2][2] = c;
    double d11_2 = -2.0 * a * c2 * s2 - 2.0 * b * (s2 * c23 + c2 * s23) - 2.0 * c * c23 * s23;
    double d11_3 = -2.0 * b * c2 * s23 - 2.0 * c * c23 * s23;
    double d22_3 = -2.0 * b * s3;
    double d23_3 = -b * s3;
    double w1 = qd[0], w2 = qd[1], w3 = qd[2];
    C[0][0] = 0.5 * (d11_2 * w2 + d11_3 * w3);
    C[0][1] = 0.5 * d11_2 * w1;
    C[0][2] = 0.5 * d11_3 * w1;
    C[1][0] = -0.5 * d11_2 * w1;
    C[1][1] = 0.5 * d22_3 * w3;
    C[1][2] = 0.5 * d22_3 * w2 + d23_3 * w3;
    C[2][0] = -0.5 * d11_3 * w1;
    C[2][1] = -0.5 * d22_3 * w2;
    C[2][2] = 0.0;
    G[0] = 0.0;
    G[1] = fp[3] * c2 + fp[4] * c23;
    G[2] = fp[4] * c23;
}

static void arm3_dynamics(const double *fp, const double *q, const double *qd,
                          double M[N][N], double C[N][N], double G[N]) {
    double c2 = cos(q[1]), s2 = sin(q[1]), c3 = cos(q[2]), s3 = sin(q[2]);
    arm3_mcg(fp, c2, s2, c3, s3, c2 * c3 - s2 * s3, s2 * c3 + c2 * s3, qd, M, C, G);
}

/* M, C, G and the linear Jacobian (the plant's case with a force) */
static void arm3_all(const double *fp, const double *q, const double *qd, double M[N][N],
                     double C[N][N], double G[N], double J[3][N]) {
    double c2 = cos(q[1]), s2 = sin(q[1]), c3 = cos(q[2]), s3 = sin(q[2]);
    double c23 = c2 * c3 - s2 * s3, s23 = s2 * c3 + c2 * s3;
    arm3_mcg(fp, c2, s2, c3, s3, c23, s23, qd, M, C, G);
    double c1 = cos(q[0]), s1 = sin(q[0]);
    double l3 = fp[7];
    double r = fp[6] * c2 + l3 * c23, h = fp[6] * s2 + l3 * s23;
    J[0][0] = -r * s1;
    J[1][0] = r * c1;
    J[2][0] = 0.0;
    J[0][1] = -h * c1;
    J[1][1] = -h * s1;
    J[2][1] = r;
    J[0][2] = -l3 * s23 * c1;
    J[1][2] = -l3 * s23 * s1;
    J[2][2] = l3 * c23;
}

/* A x = b by Cholesky; 0 when A is not positive definite */
static int cholesky_solve(double A[N][N], const double *b, double *x) {
    double L[N][N];
    for (int j = 0; j < N; j++) {
        double s = A[j][j];
        for (int k = 0; k < j; k++) s -= L[j][k] * L[j][k];
        if (!(s > 0.0)) return 0;
        double d = sqrt(s);
        L[j][j] = d;
        for (int i = j + 1; i < N; i++) {
            double r = A[i][j];
            for (int k = 0; k < j; k++) r -= L[i][k] * L[j][k];
            L[i][j] = r / d;
        }
    }
    for (int i = 0; i < N; i++) {
        double s = b[i];
        for (int k = 0; k < i; k++) s -= L[i][k] * x[k];
        x[i] = s / L[i][i];
    }
    for (int i = N - 1; i >= 0; i--) {
        double s = x[i];
        for (int k = i + 1; k < N; k++) s -= L[k][i] * x[k];
        x[i] = s / L[i][i];
    }
    return 1;
}

/* q'' of eq. (1): friction, the fault from its onset, the force through J^T; 0 if M is not
 * positive definite.  t0 is the step start (the force and the fault are read there). */
static int plant(const Model *m, double t0, const double *f, const double *q,
                 const double *qd, const double *usat, double *qdd) {
    double M[N][N], C[N][N], G[N], J[3][N], rhs[N];
    const double *pp = m->plant_p;
    int loaded = f[0] != 0.0 || f[1] != 0.0 || f[2] != 0.0;
    if (loaded)
        arm3_all(m->true_fp, q, qd, M, C, G, J);
    else
        arm3_dynamics(m->true_fp, q, qd, M, C, G);
    double onset = pp[PL_NB * N + PL_ONSET], sgn = pp[PL_NB * N + PL_SIGN];
    for (int i = 0; i < N; i++) {
        double kap = t0 >= onset ? pp[PL_KAPPA * N + i] : 1.0;
        double tau = kap * usat[i];
        double fr = pp[PL_FB * N + i] * qd[i] + pp[PL_FC * N + i] * tanh(qd[i] / pp[PL_FPSI * N + i]);
        double s = tau - G[i] - fr;
        for (int j = 0; j < N; j++) s -= C[i][j] * qd[j];
        if (loaded) s -= sgn * (J[0][i] * f[0] + J[1][i] * f[1] + J[2][i] * f[2]);
        rhs[i] = s;
    }
    return cholesky_solve(M, rhs, qdd);
}

static void saturate(const double *pp, const double *u, double *usat) {
    for (int i = 0; i < N; i++) {
        double lim = pp[PL_UMAX * N + i];
        usat[i] = u[i] > lim ? lim : (u[i] < -lim ? -lim : u[i]);
    }
}

/* ---------------------------------------------------------------- the laws */
static int bc_law(const Model *m, const double *y, const double *v, double ref[3][N],
                  double *u) {
    double M0[N][N], C0[N][N], G0[N], alpha[N], alphad[N];
    const double *cp = m->ctrl_p;
    arm3_dynamics(m->nom_fp, y, v, M0, C0, G0);
    for (int i = 0; i < N; i++) {
        double k1 = cp[BC_K1 * N + i];
        double e1 = y[i] - ref[0][i];
        alpha[i] = ref[1][i] - k1 * e1;
        alphad[i] = ref[2][i] - k1 * (v[i] - ref[1][i]);
    }
    for (int i = 0; i < N; i++) {
        double e1 = y[i] - ref[0][i];
        double s = -cp[BC_K2 * N + i] * (v[i] - alpha[i]) - e1 + G0[i];
        for (int j = 0; j < N; j++) s += C0[i][j] * alpha[j] + M0[i][j] * alphad[j];
        u[i] = s;
    }
    for (int i = 0; i < N; i++)
        if (!isfinite(u[i])) return 0;
    return 1;
}

static double spow(double x, double c) { return x != 0.0 ? copysign(pow(fabs(x), c), x) : 0.0; }

static double g_fal(double x, double lam, double eps) {
    return fabs(x) > eps ? 0.5 * (x + copysign(pow(fabs(x), lam), x)) : x;
}

/* eqs. (29), (33), (34) with the NESO's estimates, and the NESO's derivative, eq. (17) */
static int proposed_law(const Model *m, const double *y, const double *xh, double ref[3][N],
                        double bnd[6][N], double *u, double *usat, double *dxh) {
    double M0[N][N], C0[N][N], G0[N], z[N], phi[N], alpha[N], alphad[N], rhs[N], acc[N];
    const double *cp = m->ctrl_p, *v = xh + N;
    arm3_dynamics(m->nom_fp, y, v, M0, C0, G0);
    double zreg = cp[FB_NB * N + FB_ZREG], margin = cp[FB_NB * N + FB_GUARD];
    for (int i = 0; i < N; i++) {
        double k10 = cp[FB_K10 * N + i], k11 = cp[FB_K11 * N + i], beta = cp[FB_BETA * N + i];
        double xdd = ref[1][i], el = bnd[0][i], eld = bnd[1][i], eldd = bnd[2][i];
        double eu = bnd[3][i], eud = bnd[4][i], eudd = bnd[5][i];
        double e = y[i] - ref[0][i];
        double w = margin * (eu - el), lo = el + w, hi = eu - w;
        if (e < lo) e = lo;
        else if (e > hi) e = hi;
        double a = e - el, b = eu - e;
        double zi = 0.5 * log(a / b);
        double ph = 0.5 * (1.0 / a + 1.0 / b);
        double p0 = -0.5 * (eld / a + eud / b);
        double az = fabs(zi), pz = pow(az, beta);
        double Nn = -k10 * zi - k11 * copysign(pz, zi) - p0;
        z[i] = zi;
        phi[i] = ph;
        alpha[i] = xdd + Nn / ph;
        double ed = v[i] - xdd, ad = ed - eld, bd = eud - ed;
        double zd = 0.5 * (ad / a - bd / b);
        double phd = -0.5 * (ad / (a * a) + bd / (b * b));
        double p0d = -0.5 * (eldd / a - eld * ad / (a * a) + eudd / b - eud * bd / (b * b));
        double dpow = az >= zreg ? pz / az : pow(zreg, beta - 1.0);
        double Nd = -k10 * zd - k11 * beta * dpow * zd - p0d;
        alphad[i] = ref[2][i] + (Nd * ph - Nn * phd) / (ph * ph);
    }
    for (int i = 0; i < N; i++) {
        double e2 = v[i] - alpha[i];
        double s = -phi[i] * z[i] - cp[FB_K20 * N + i] * e2
                   - cp[FB_K21 * N + i] * spow(e2, cp[FB_BETA * N + i]);
        s += G0[i];
        for (int j = 0; j < N; j++) s += C0[i][j] * alpha[j] + M0[i][j] * alphad[j];
        double x3 = 0.0;
        for (int j = 0; j < N; j++) x3 += M0[i][j] * xh[2 * N + j];
        u[i] = s - x3;
    }
    for (int i = 0; i < N; i++)
        if (!isfinite(u[i])) return 0;
    saturate(m->plant_p, u, usat);
    /* the NESO on (y, usat) with M0(y), C0(y, x2^), G0(y) */
    const double *op = m->obs_p;
    for (int i = 0; i < N; i++) {
        double s = usat[i] - G0[i];
        for (int j = 0; j < N; j++) s -= C0[i][j] * xh[N + j];
        rhs[i] = s;
    }
    if (!cholesky_solve(M0, rhs, acc)) return 0;
    for (int i = 0; i < N; i++) {
        double gam = op[NE_GAMMA * N + i];
        double g = g_fal(y[i] - xh[i], op[NE_LAM * N + i], op[NE_EPS * N + i]);
        dxh[i] = xh[N + i] + 3.0 * gam * g;
        dxh[N + i] = acc[i] + xh[2 * N + i] + 3.0 * gam * gam * g;
        dxh[2 * N + i] = gam * gam * gam * g;
    }
    return 1;
}

/* ---------------------------------------------------------------- the loop */
/* stats (4N + 1): sum e^2 (RMS window), steps outside the bounds, max |e|, max e / bound,
 * the RMS window's step count.  Returns the next step, or -(k + 1) on a failure at step k. */
#define LOOP(NX, ...)                                                                     \
    double K[4][NX], Xs[NX], ref[3][N], bnd[6][N], f[3], u[N], usat[N];                     \
    for (long k = k0; k < k1; k++) {                                                        \
        double t = k * dt;                                                                  \
        f[0] = f[1] = f[2] = 0.0;                                                           \
        if (m->force_t <= t) memcpy(f, m->force_v, sizeof f);                               \
        for (int s = 0; s < 4; s++) {                                                       \
            double cs = s == 0 ? 0.0 : (s == 3 ? 1.0 : 0.5);                                \
            double ts = t + cs * dt;                                                        \
            for (int i = 0; i < NX; i++) Xs[i] = s > 0 ? X[i] + cs * dt * K[s - 1][i] : X[i]; \
            __VA_ARGS__                                                                     \
            if (s == 0) {                                                                   \
                int in_rms = k >= rms_k0 && k <= rms_k1;                                    \
                if (in_rms) stats[4 * N] += 1.0;                                            \
                for (int i = 0; i < N; i++) {                                               \
                    double e = X[i] - ref[0][i], ae = fabs(e);                              \
                    if (in_rms) stats[i] += e * e;                                          \
                    if (e <= bnd[0][i] || e >= bnd[3][i]) stats[N + i] += 1.0;              \
                    if (ae > stats[2 * N + i]) stats[2 * N + i] = ae;                       \
                    double r = e >= 0.0 ? e / bnd[3][i] : e / bnd[0][i];                    \
                    if (r > stats[3 * N + i]) stats[3 * N + i] = r;                         \
                }                                                                           \
                if (k == nsteps) return k + 1;                                              \
            }                                                                               \
        }                                                                                   \
        int bad = 0;                                                                        \
        for (int i = 0; i < NX; i++) {                                                      \
            X[i] += dt / 6.0 * (K[0][i] + 2.0 * K[1][i] + 2.0 * K[2][i] + K[3][i]);         \
            bad |= !isfinite(X[i]);                                                         \
        }                                                                                   \
        if (bad) return -(k + 1);                                                           \
    }                                                                                       \
    return k1;

long bc_run(const Model *m, double *X, long k0, long k1, long nsteps, double dt, long rms_k0,
            long rms_k1, double *stats) {
    LOOP(2 * N, {
        const double *q = Xs, *qd = Xs + N;
        if (s != 2) reference(m->ref_fp, ts, ref);
        if (s == 0) funnel(m->fun_fp, ts, bnd); /* for the statistics only */
        if (!bc_law(m, q, qd, ref, u)) return -(k + 1);
        saturate(m->plant_p, u, usat);
        double qdd[N];
        if (!plant(m, t, f, q, qd, usat, qdd)) return -(k + 1);
        for (int i = 0; i < N; i++) {
            K[s][i] = qd[i];
            K[s][N + i] = qdd[i];
        }
    })
}

long proposed_run(const Model *m, double *X, long k0, long k1, long nsteps, double dt,
                  long rms_k0, long rms_k1, double *stats) {
    LOOP(5 * N, {
        const double *q = Xs, *qd = Xs + N, *xh = Xs + 2 * N;
        if (s != 2) {
            reference(m->ref_fp, ts, ref);
            funnel(m->fun_fp, ts, bnd);
        }
        double dxh[3 * N], qdd[N];
        if (!proposed_law(m, q, xh, ref, bnd, u, usat, dxh)) return -(k + 1);
        if (!plant(m, t, f, q, qd, usat, qdd)) return -(k + 1);
        for (int i = 0; i < N; i++) {
            K[s][i] = qd[i];
            K[s][N + i] = qdd[i];
        }
        for (int i = 0; i < 3 * N; i++) K[s][2 * N + i] = dxh[i];
    })
}
