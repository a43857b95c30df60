/*@ block prelude */
/* @FILE@: the configured controller of scenario "@SCENARIO@", written by `ftoc codegen`.
 *
 * C99 with <math.h>, <stddef.h>, <stdint.h>, <string.h> only: no dynamic allocation, no
 * mutable globals (all state lives in ftoc_state), bounded loops, no recursion.  Every
 * gain, bound and nominal-model parameter of the scenario is a constant below.
 *
 * Each function mirrors one kernel of ftoc (named in its comment) in the same order of
 * floating-point operations; `ftoc codegen --check` and ftoc's tests compare the two
 * sample by sample.  Compile with -ffp-contract=off (no fused multiply-add) and without
 * -ffast-math to keep that agreement.
 *
 * Precision: @PRECISION@.
 */
#include "ftoc_controller.h"

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

@MATH_MACROS@

#define FTOC_MAGIC 0x66746f63u /* "ftoc": the state has been reset */
/*@ end */

/*@ block consts_saturation */
/* the actuator limits the controller knows, N.m (plant.saturation; eq. 35) */
static const ftoc_real UMAX[FTOC_N] = @UMAX@;
/*@ end */

/*@ block consts_reference */
/* the reference: a sum of sines per joint (reference.*, rad and rad/s) */
#define REF_TERMS @REF_TERMS@
static const ftoc_real REF_OFFSET[FTOC_N] = @REF_OFFSET@;
static const ftoc_real REF_AMPLITUDE[FTOC_N][REF_TERMS] = @REF_AMPLITUDE@;
static const ftoc_real REF_OMEGA[FTOC_N][REF_TERMS] = @REF_OMEGA@;
static const ftoc_real REF_PHASE[FTOC_N][REF_TERMS] = @REF_PHASE@;
/*@ end */

/*@ block consts_funnel */
/* the bounds: rho(t) = (rho0 - rho_inf) exp(-rate t) + rho_inf, row 0 the lower side
 * (el = -rho), row 1 the upper side (eu = +rho) (funnel.lower, funnel.upper) */
static const ftoc_real FUN_RHO0[2][FTOC_N] = @FUN_RHO0@;
static const ftoc_real FUN_RHO_INF[2][FTOC_N] = @FUN_RHO_INF@;
static const ftoc_real FUN_RATE[2][FTOC_N] = @FUN_RATE@;
/*@ end */

/*@ block consts_bc */
/* BC's gains (controller.K1, controller.K2) */
static const ftoc_real BC_K1[FTOC_N] = @BC_K1@;
static const ftoc_real BC_K2[FTOC_N] = @BC_K2@;
/*@ end */

/*@ block consts_fbcst */
/* the gains of eqs. (29)-(30) (controller.K10, K11, K20, K21, beta, z_reg, guard) */
static const ftoc_real K10[FTOC_N] = @K10@;
static const ftoc_real K11[FTOC_N] = @K11@;
static const ftoc_real K20[FTOC_N] = @K20@;
static const ftoc_real K21[FTOC_N] = @K21@;
static const ftoc_real BETA[FTOC_N] = @BETA@;
#define Z_REG @Z_REG@
#define GUARD @GUARD@
/*@ end */

/*@ block consts_ppc */
/* PPC's parameters (controller.k1, k2, rho2_0, rho2_inf, l2, guard) */
static const ftoc_real PPC_K1[FTOC_N] = @PPC_K1@;
static const ftoc_real PPC_K2[FTOC_N] = @PPC_K2@;
static const ftoc_real PPC_RHO2_0[FTOC_N] = @PPC_RHO2_0@;
static const ftoc_real PPC_RHO2_INF[FTOC_N] = @PPC_RHO2_INF@;
static const ftoc_real PPC_L2[FTOC_N] = @PPC_L2@;
#define PPC_GUARD @PPC_GUARD@
/*@ end */

/*@ block consts_neso */
/* the NESO of eqs. (17)-(18) (controller.observer.gamma, eps, lam) */
static const ftoc_real NESO_GAMMA[FTOC_N] = @NESO_GAMMA@;
static const ftoc_real NESO_EPS[FTOC_N] = @NESO_EPS@;
static const ftoc_real NESO_LAM[FTOC_N] = @NESO_LAM@;
/*@ end */

/*@ block consts_disc */
/* the observer's step over a sample: @DISC_NAME@, @DISC_RATE@ substep(s) of DISC_H s
 * (controller.observer.discretisation, rate) */
#define DISC_RATE @DISC_RATE@
#define DISC_H @DISC_H@
/*@ end */

/*@ block consts_zoh */
/* the exact zero-order-hold matrices of each joint's linear observer over DISC_H:
 * x+ = Phi x + Gw w + Gy y (ftoc.discrete.zoh_matrices) */
static const ftoc_real ZOH_PHI[FTOC_N][9] = @ZOH_PHI@;
static const ftoc_real ZOH_GW[FTOC_N][3] = @ZOH_GW@;
static const ftoc_real ZOH_GY[FTOC_N][3] = @ZOH_GY@;
/*@ end */

/*@ block consts_arm3 */
/* the paper's 3-DOF arm reduced to its five constants (ftoc.robots.elbow.arm3_constants) */
#define ARM_A @ARM_A@
#define ARM_B @ARM_B@
#define ARM_C @ARM_C@
#define ARM_G2 @ARM_G2@
#define ARM_G3 @ARM_G3@
/*@ end */

/*@ block consts_tree */
/* the kinematic tree (ftoc.robots.tree's packing): per joint its parent (-1: the base) and
 * type (0 revolute, 1 prismatic); TREE_FP: gravity, end-effector origin, then 22 numbers per
 * joint (rest rotation R0, origin p0, mass, centre of mass, inertia Ixx Iyy Izz Ixy Ixz Iyz) */
static const int TREE_PARENT[FTOC_N] = @TREE_PARENT@;
static const int TREE_TYPE[FTOC_N] = @TREE_TYPE@;
static const ftoc_real TREE_FP[6 + 22 * FTOC_N] = @TREE_FP@;
/*@ end */

/*@ block arm3 */
/* M(q), Christoffel-form C(q, qd), G(q) of the arm: ftoc.robots.elbow.arm3_dynamics */
static void robot_dynamics(ftoc_model_work *w, const ftoc_real q[FTOC_N],
                           const ftoc_real qd[FTOC_N])
{
    const ftoc_real c2 = COS(q[1]);
    const ftoc_real s2 = SIN(q[1]);
    const ftoc_real c3 = COS(q[2]);
    const ftoc_real s3 = SIN(q[2]);
    const ftoc_real c23 = c2 * c3 - s2 * s3;
    const ftoc_real s23 = s2 * c3 + c2 * s3;
    const ftoc_real a = ARM_A;
    const ftoc_real b = ARM_B;
    const ftoc_real c = ARM_C;
    ftoc_real (*M)[FTOC_N] = w->M;
    ftoc_real (*C)[FTOC_N] = w->C;
    ftoc_real *G = w->G;
    ftoc_real d11_2, d11_3, d22_3, d23_3, w1, w2, w3;
    M[0][0] = a * c2 * c2 + R(2.0) * b * c2 * c23 + c * c23 * c23;
    M[0][1] = R(0.0);
    M[0][2] = R(0.0);
    M[1][0] = R(0.0);
    M[2][0] = R(0.0);
    M[1][1] = a + c + R(2.0) * b * c3;
    M[1][2] = c + b * c3;
    M[2][1] = M[1][2];
    M[2][2] = c;
    d11_2 = -R(2.0) * a * c2 * s2 - R(2.0) * b * (s2 * c23 + c2 * s23)
            - R(2.0) * c * c23 * s23;
    d11_3 = -R(2.0) * b * c2 * s23 - R(2.0) * c * c23 * s23;
    d22_3 = -R(2.0) * b * s3;
    d23_3 = -b * s3;
    w1 = qd[0];
    w2 = qd[1];
    w3 = qd[2];
    C[0][0] = R(0.5) * (d11_2 * w2 + d11_3 * w3);
    C[0][1] = R(0.5) * d11_2 * w1;
    C[0][2] = R(0.5) * d11_3 * w1;
    C[1][0] = -R(0.5) * d11_2 * w1;
    C[1][1] = R(0.5) * d22_3 * w3;
    C[1][2] = R(0.5) * d22_3 * w2 + d23_3 * w3;
    C[2][0] = -R(0.5) * d11_3 * w1;
    C[2][1] = -R(0.5) * d22_3 * w2;
    C[2][2] = R(0.0);
    G[0] = R(0.0);
    G[1] = ARM_G2 * c2 + ARM_G3 * c23;
    G[2] = ARM_G3 * c23;
}
/*@ end */

/*@ block tree */
/* the tree kernels' workspace layout, per joint (ftoc.robots.tree) */
#define W_R 0
#define W_O 9
#define W_S 12
#define W_SD 18
#define W_V 24
#define W_M 30
#define W_MC 31
#define W_IO 34
#define W_MCD 40
#define W_IOD 43
#define W_H 49
#define W_STRIDE 55
#define FP_GRAVITY 0
#define FP_HEAD 6
#define FP_STRIDE 22
#define FP_P0 9
#define FP_MASS 12
#define FP_COM 13
#define FP_INERTIA 16

/* forward kinematics: ftoc.robots.tree._tree_fk */
static void tree_fk(const ftoc_real q[FTOC_N], ftoc_real *w)
{
    const ftoc_real *fp = TREE_FP;
    int k;
    for (k = 0; k < FTOC_N; ++k) {
        const int par = TREE_PARENT[k];
        const int b = FP_HEAD + FP_STRIDE * k;
        const int wk = W_STRIDE * k;
        const ftoc_real r00 = fp[b + 0], r01 = fp[b + 1], r02 = fp[b + 2];
        const ftoc_real r10 = fp[b + 3], r11 = fp[b + 4], r12 = fp[b + 5];
        const ftoc_real r20 = fp[b + 6], r21 = fp[b + 7], r22 = fp[b + 8];
        const ftoc_real px = fp[b + FP_P0], py = fp[b + FP_P0 + 1], pz = fp[b + FP_P0 + 2];
        ftoc_real a00, a01, a02, a10, a11, a12, a20, a21, a22, ox, oy, oz, qk;
        if (par < 0) {
            a00 = r00; a01 = r01; a02 = r02;
            a10 = r10; a11 = r11; a12 = r12;
            a20 = r20; a21 = r21; a22 = r22;
            ox = px; oy = py; oz = pz;
        } else {
            const int wp = W_STRIDE * par;
            const ftoc_real b00 = w[wp + 0], b01 = w[wp + 1], b02 = w[wp + 2];
            const ftoc_real b10 = w[wp + 3], b11 = w[wp + 4], b12 = w[wp + 5];
            const ftoc_real b20 = w[wp + 6], b21 = w[wp + 7], b22 = w[wp + 8];
            a00 = b00 * r00 + b01 * r10 + b02 * r20;
            a01 = b00 * r01 + b01 * r11 + b02 * r21;
            a02 = b00 * r02 + b01 * r12 + b02 * r22;
            a10 = b10 * r00 + b11 * r10 + b12 * r20;
            a11 = b10 * r01 + b11 * r11 + b12 * r21;
            a12 = b10 * r02 + b11 * r12 + b12 * r22;
            a20 = b20 * r00 + b21 * r10 + b22 * r20;
            a21 = b20 * r01 + b21 * r11 + b22 * r21;
            a22 = b20 * r02 + b21 * r12 + b22 * r22;
            ox = w[wp + W_O] + b00 * px + b01 * py + b02 * pz;
            oy = w[wp + W_O + 1] + b10 * px + b11 * py + b12 * pz;
            oz = w[wp + W_O + 2] + b20 * px + b21 * py + b22 * pz;
        }
        qk = q[k];
        if (TREE_TYPE[k] == 0) {
            const ftoc_real c = COS(qk);
            const ftoc_real s = SIN(qk);
            w[wk + 0] = a00 * c + a01 * s;
            w[wk + 1] = a01 * c - a00 * s;
            w[wk + 3] = a10 * c + a11 * s;
            w[wk + 4] = a11 * c - a10 * s;
            w[wk + 6] = a20 * c + a21 * s;
            w[wk + 7] = a21 * c - a20 * s;
        } else {
            w[wk + 0] = a00;
            w[wk + 1] = a01;
            w[wk + 3] = a10;
            w[wk + 4] = a11;
            w[wk + 6] = a20;
            w[wk + 7] = a21;
            ox += qk * a02;
            oy += qk * a12;
            oz += qk * a22;
        }
        w[wk + 2] = a02;
        w[wk + 5] = a12;
        w[wk + 8] = a22;
        w[wk + W_O] = ox;
        w[wk + W_O + 1] = oy;
        w[wk + W_O + 2] = oz;
    }
}

/* M, Christoffel-form C and G from the joint frames: ftoc.robots.tree._tree_mcg */
static void tree_mcg(const ftoc_real qd[FTOC_N], ftoc_real *w, ftoc_real M[FTOC_N][FTOC_N],
                     ftoc_real C[FTOC_N][FTOC_N], ftoc_real G[FTOC_N])
{
    const ftoc_real *fp = TREE_FP;
    const ftoc_real gx = fp[FP_GRAVITY], gy = fp[FP_GRAVITY + 1], gz = fp[FP_GRAVITY + 2];
    int k, i, j, a, d;
    for (k = 0; k < FTOC_N; ++k) {
        const int par = TREE_PARENT[k];
        const int b = FP_HEAD + FP_STRIDE * k;
        const int wk = W_STRIDE * k;
        const ftoc_real r00 = w[wk + 0], r01 = w[wk + 1], r02 = w[wk + 2];
        const ftoc_real r10 = w[wk + 3], r11 = w[wk + 4], r12 = w[wk + 5];
        const ftoc_real r20 = w[wk + 6], r21 = w[wk + 7], r22 = w[wk + 8];
        const ftoc_real ox = w[wk + W_O], oy = w[wk + W_O + 1], oz = w[wk + W_O + 2];
        ftoc_real sax, say, saz, slx, sly, slz, vlx, vly, vlz, wx, wy, wz, qdk;
        ftoc_real m, clx, cly, clz, cx, cy, cz, lxx, lyy, lzz, lxy, lxz, lyz;
        ftoc_real t00, t01, t02, t10, t11, t12, t20, t21, t22;
        ftoc_real ixx, iyy, izz, ixy, ixz, iyz, cdx, cdy, cdz, mcx, mcy, mcz, cc;
        ftoc_real jxx, jyy, jzz, jxy, jxz, jyz;
        ftoc_real n00, n01, n02, n10, n11, n12, n20, n21, n22, mcdx, mcdy, mcdz, ccd2;
        if (TREE_TYPE[k] == 0) {
            sax = r02;
            say = r12;
            saz = r22;
            slx = oy * saz - oz * say;
            sly = oz * sax - ox * saz;
            slz = ox * say - oy * sax;
        } else {
            slx = r02;
            sly = r12;
            slz = r22;
            sax = R(0.0);
            say = R(0.0);
            saz = R(0.0);
        }
        qdk = qd[k];
        if (par < 0) {
            vlx = slx * qdk;
            vly = sly * qdk;
            vlz = slz * qdk;
            wx = sax * qdk;
            wy = say * qdk;
            wz = saz * qdk;
        } else {
            const int wp = W_STRIDE * par;
            vlx = w[wp + W_V] + slx * qdk;
            vly = w[wp + W_V + 1] + sly * qdk;
            vlz = w[wp + W_V + 2] + slz * qdk;
            wx = w[wp + W_V + 3] + sax * qdk;
            wy = w[wp + W_V + 4] + say * qdk;
            wz = w[wp + W_V + 5] + saz * qdk;
        }
        w[wk + W_S] = slx;
        w[wk + W_S + 1] = sly;
        w[wk + W_S + 2] = slz;
        w[wk + W_S + 3] = sax;
        w[wk + W_S + 4] = say;
        w[wk + W_S + 5] = saz;
        w[wk + W_V] = vlx;
        w[wk + W_V + 1] = vly;
        w[wk + W_V + 2] = vlz;
        w[wk + W_V + 3] = wx;
        w[wk + W_V + 4] = wy;
        w[wk + W_V + 5] = wz;
        w[wk + W_SD] = wy * slz - wz * sly + vly * saz - vlz * say;
        w[wk + W_SD + 1] = wz * slx - wx * slz + vlz * sax - vlx * saz;
        w[wk + W_SD + 2] = wx * sly - wy * slx + vlx * say - vly * sax;
        w[wk + W_SD + 3] = wy * saz - wz * say;
        w[wk + W_SD + 4] = wz * sax - wx * saz;
        w[wk + W_SD + 5] = wx * say - wy * sax;
        m = fp[b + FP_MASS];
        clx = fp[b + FP_COM];
        cly = fp[b + FP_COM + 1];
        clz = fp[b + FP_COM + 2];
        cx = ox + r00 * clx + r01 * cly + r02 * clz;
        cy = oy + r10 * clx + r11 * cly + r12 * clz;
        cz = oz + r20 * clx + r21 * cly + r22 * clz;
        lxx = fp[b + FP_INERTIA];
        lyy = fp[b + FP_INERTIA + 1];
        lzz = fp[b + FP_INERTIA + 2];
        lxy = fp[b + FP_INERTIA + 3];
        lxz = fp[b + FP_INERTIA + 4];
        lyz = fp[b + FP_INERTIA + 5];
        t00 = r00 * lxx + r01 * lxy + r02 * lxz;
        t01 = r00 * lxy + r01 * lyy + r02 * lyz;
        t02 = r00 * lxz + r01 * lyz + r02 * lzz;
        t10 = r10 * lxx + r11 * lxy + r12 * lxz;
        t11 = r10 * lxy + r11 * lyy + r12 * lyz;
        t12 = r10 * lxz + r11 * lyz + r12 * lzz;
        t20 = r20 * lxx + r21 * lxy + r22 * lxz;
        t21 = r20 * lxy + r21 * lyy + r22 * lyz;
        t22 = r20 * lxz + r21 * lyz + r22 * lzz;
        ixx = t00 * r00 + t01 * r01 + t02 * r02;
        iyy = t10 * r10 + t11 * r11 + t12 * r12;
        izz = t20 * r20 + t21 * r21 + t22 * r22;
        ixy = t00 * r10 + t01 * r11 + t02 * r12;
        ixz = t00 * r20 + t01 * r21 + t02 * r22;
        iyz = t10 * r20 + t11 * r21 + t12 * r22;
        cdx = vlx + wy * cz - wz * cy;
        cdy = vly + wz * cx - wx * cz;
        cdz = vlz + wx * cy - wy * cx;
        mcx = m * cx;
        mcy = m * cy;
        mcz = m * cz;
        cc = cx * cx + cy * cy + cz * cz;
        jxx = ixx + m * cc - mcx * cx;
        jyy = iyy + m * cc - mcy * cy;
        jzz = izz + m * cc - mcz * cz;
        jxy = ixy - mcx * cy;
        jxz = ixz - mcx * cz;
        jyz = iyz - mcy * cz;
        n00 = wy * ixz - wz * ixy;
        n01 = wy * iyz - wz * iyy;
        n02 = wy * izz - wz * iyz;
        n10 = wz * ixx - wx * ixz;
        n11 = wz * ixy - wx * iyz;
        n12 = wz * ixz - wx * izz;
        n20 = wx * ixy - wy * ixx;
        n21 = wx * iyy - wy * ixy;
        n22 = wx * iyz - wy * ixz;
        mcdx = m * cdx;
        mcdy = m * cdy;
        mcdz = m * cdz;
        ccd2 = R(2.0) * (cx * mcdx + cy * mcdy + cz * mcdz);
        w[wk + W_IOD] = R(2.0) * n00 + ccd2 - R(2.0) * mcdx * cx;
        w[wk + W_IOD + 1] = R(2.0) * n11 + ccd2 - R(2.0) * mcdy * cy;
        w[wk + W_IOD + 2] = R(2.0) * n22 + ccd2 - R(2.0) * mcdz * cz;
        w[wk + W_IOD + 3] = n01 + n10 - mcdx * cy - mcdy * cx;
        w[wk + W_IOD + 4] = n02 + n20 - mcdx * cz - mcdz * cx;
        w[wk + W_IOD + 5] = n12 + n21 - mcdy * cz - mcdz * cy;
        w[wk + W_M] = m;
        w[wk + W_MC] = mcx;
        w[wk + W_MC + 1] = mcy;
        w[wk + W_MC + 2] = mcz;
        w[wk + W_IO] = jxx;
        w[wk + W_IO + 1] = jyy;
        w[wk + W_IO + 2] = jzz;
        w[wk + W_IO + 3] = jxy;
        w[wk + W_IO + 4] = jxz;
        w[wk + W_IO + 5] = jyz;
        w[wk + W_MCD] = mcdx;
        w[wk + W_MCD + 1] = mcdy;
        w[wk + W_MCD + 2] = mcdz;
        w[wk + W_H] = m * vlx + wy * mcz - wz * mcy;
        w[wk + W_H + 1] = m * vly + wz * mcx - wx * mcz;
        w[wk + W_H + 2] = m * vlz + wx * mcy - wy * mcx;
        w[wk + W_H + 3] = mcy * vlz - mcz * vly + jxx * wx + jxy * wy + jxz * wz;
        w[wk + W_H + 4] = mcz * vlx - mcx * vlz + jxy * wx + jyy * wy + jyz * wz;
        w[wk + W_H + 5] = mcx * vly - mcy * vlx + jxz * wx + jyz * wy + jzz * wz;
    }
    for (i = 0; i < FTOC_N; ++i) {
        for (j = 0; j < FTOC_N; ++j) {
            M[i][j] = R(0.0);
            C[i][j] = R(0.0);
        }
    }
    for (a = FTOC_N - 1; a >= 0; --a) {
        const int wa = W_STRIDE * a;
        const ftoc_real slx = w[wa + W_S], sly = w[wa + W_S + 1], slz = w[wa + W_S + 2];
        const ftoc_real sax = w[wa + W_S + 3], say = w[wa + W_S + 4], saz = w[wa + W_S + 5];
        const ftoc_real dlx = w[wa + W_SD], dly = w[wa + W_SD + 1], dlz = w[wa + W_SD + 2];
        const ftoc_real dax = w[wa + W_SD + 3], day = w[wa + W_SD + 4];
        const ftoc_real daz = w[wa + W_SD + 5];
        const ftoc_real m = w[wa + W_M];
        const ftoc_real hx = w[wa + W_MC], hy = w[wa + W_MC + 1], hz = w[wa + W_MC + 2];
        const ftoc_real jxx = w[wa + W_IO], jyy = w[wa + W_IO + 1], jzz = w[wa + W_IO + 2];
        const ftoc_real jxy = w[wa + W_IO + 3], jxz = w[wa + W_IO + 4];
        const ftoc_real jyz = w[wa + W_IO + 5];
        const ftoc_real ex = w[wa + W_MCD], ey = w[wa + W_MCD + 1], ez = w[wa + W_MCD + 2];
        const ftoc_real kxx = w[wa + W_IOD], kyy = w[wa + W_IOD + 1];
        const ftoc_real kzz = w[wa + W_IOD + 2], kxy = w[wa + W_IOD + 3];
        const ftoc_real kxz = w[wa + W_IOD + 4], kyz = w[wa + W_IOD + 5];
        const ftoc_real plx = w[wa + W_H], ply = w[wa + W_H + 1], plz = w[wa + W_H + 2];
        const ftoc_real pax = w[wa + W_H + 3], pay = w[wa + W_H + 4], paz = w[wa + W_H + 5];
        const ftoc_real f0 = m * slx + say * hz - saz * hy;
        const ftoc_real f1 = m * sly + saz * hx - sax * hz;
        const ftoc_real f2 = m * slz + sax * hy - say * hx;
        const ftoc_real f3 = hy * slz - hz * sly + jxx * sax + jxy * say + jxz * saz;
        const ftoc_real f4 = hz * slx - hx * slz + jxy * sax + jyy * say + jyz * saz;
        const ftoc_real f5 = hx * sly - hy * slx + jxz * sax + jyz * say + jzz * saz;
        const ftoc_real dfx = R(0.5) * (say * ez - saz * ey);
        const ftoc_real dfy = R(0.5) * (saz * ex - sax * ez);
        const ftoc_real dfz = R(0.5) * (sax * ey - say * ex);
        const ftoc_real dnx = R(0.5) * (ey * slz - ez * sly + kxx * sax + kxy * say
                                        + kxz * saz);
        const ftoc_real dny = R(0.5) * (ez * slx - ex * slz + kxy * sax + kyy * say
                                        + kyz * saz);
        const ftoc_real dnz = R(0.5) * (ex * sly - ey * slx + kxz * sax + kyz * say
                                        + kzz * saz);
        const ftoc_real efx = R(0.5) * (say * plz - saz * ply);
        const ftoc_real efy = R(0.5) * (saz * plx - sax * plz);
        const ftoc_real efz = R(0.5) * (sax * ply - say * plx);
        const ftoc_real enx = R(0.5) * (say * paz - saz * pay + sly * plz - slz * ply);
        const ftoc_real eny = R(0.5) * (saz * pax - sax * paz + slz * plx - slx * plz);
        const ftoc_real enz = R(0.5) * (sax * pay - say * pax + slx * ply - sly * plx);
        const ftoc_real t0 = m * dlx + day * hz - daz * hy + dfx + efx;
        const ftoc_real t1 = m * dly + daz * hx - dax * hz + dfy + efy;
        const ftoc_real t2 = m * dlz + dax * hy - day * hx + dfz + efz;
        const ftoc_real t3 = hy * dlz - hz * dly + jxx * dax + jxy * day + jxz * daz + dnx
                             + enx;
        const ftoc_real t4 = hz * dlx - hx * dlz + jxy * dax + jyy * day + jyz * daz + dny
                             + eny;
        const ftoc_real t5 = hx * dly - hy * dlx + jxz * dax + jyz * day + jzz * daz + dnz
                             + enz;
        const ftoc_real u0 = dfx - efx, u1 = dfy - efy, u2 = dfz - efz;
        const ftoc_real u3 = dnx - enx, u4 = dny - eny, u5 = dnz - enz;
        int bj = TREE_PARENT[a];
        const int par = TREE_PARENT[a];
        G[a] = -(m * (slx * gx + sly * gy + slz * gz)
                 + sax * (hy * gz - hz * gy) + say * (hz * gx - hx * gz)
                 + saz * (hx * gy - hy * gx));
        M[a][a] = f0 * slx + f1 * sly + f2 * slz + f3 * sax + f4 * say + f5 * saz;
        C[a][a] = t0 * slx + t1 * sly + t2 * slz + t3 * sax + t4 * say + t5 * saz;
        /* the strict ancestors b of a: at most FTOC_N - 1 of them (parent[k] < k) */
        for (d = 0; d < FTOC_N && bj >= 0; ++d) {
            const int wb = W_STRIDE * bj;
            const ftoc_real s0 = w[wb + W_S], s1 = w[wb + W_S + 1], s2 = w[wb + W_S + 2];
            const ftoc_real s3 = w[wb + W_S + 3], s4 = w[wb + W_S + 4];
            const ftoc_real s5 = w[wb + W_S + 5];
            const ftoc_real mab = f0 * s0 + f1 * s1 + f2 * s2 + f3 * s3 + f4 * s4 + f5 * s5;
            M[a][bj] = mab;
            M[bj][a] = mab;
            C[bj][a] = t0 * s0 + t1 * s1 + t2 * s2 + t3 * s3 + t4 * s4 + t5 * s5;
            C[a][bj] = (f0 * w[wb + W_SD] + f1 * w[wb + W_SD + 1] + f2 * w[wb + W_SD + 2]
                        + f3 * w[wb + W_SD + 3] + f4 * w[wb + W_SD + 4]
                        + f5 * w[wb + W_SD + 5]
                        + u0 * s0 + u1 * s1 + u2 * s2 + u3 * s3 + u4 * s4 + u5 * s5);
            bj = TREE_PARENT[bj];
        }
        if (par >= 0) {
            const int wp = W_STRIDE * par;
            w[wp + W_M] += m;
            w[wp + W_MC] += hx;
            w[wp + W_MC + 1] += hy;
            w[wp + W_MC + 2] += hz;
            w[wp + W_IO] += jxx;
            w[wp + W_IO + 1] += jyy;
            w[wp + W_IO + 2] += jzz;
            w[wp + W_IO + 3] += jxy;
            w[wp + W_IO + 4] += jxz;
            w[wp + W_IO + 5] += jyz;
            w[wp + W_MCD] += ex;
            w[wp + W_MCD + 1] += ey;
            w[wp + W_MCD + 2] += ez;
            w[wp + W_IOD] += kxx;
            w[wp + W_IOD + 1] += kyy;
            w[wp + W_IOD + 2] += kzz;
            w[wp + W_IOD + 3] += kxy;
            w[wp + W_IOD + 4] += kxz;
            w[wp + W_IOD + 5] += kyz;
            w[wp + W_H] += plx;
            w[wp + W_H + 1] += ply;
            w[wp + W_H + 2] += plz;
            w[wp + W_H + 3] += pax;
            w[wp + W_H + 4] += pay;
            w[wp + W_H + 5] += paz;
        }
    }
}

/* M(q), C(q, qd), G(q) of the tree: ftoc.robots.tree.tree_dynamics */
static void robot_dynamics(ftoc_model_work *w, const ftoc_real q[FTOC_N],
                           const ftoc_real qd[FTOC_N])
{
    tree_fk(q, w->tree);
    tree_mcg(qd, w->tree, w->M, w->C, w->G);
}
/*@ end */

/*@ block cholesky */
/* Solve A x = b by Cholesky (A = w->M, b = w->rhs, x = w->acc, L scratch); 0 if A is not
 * numerically positive definite: ftoc.robots.model.cholesky_solve */
static int cholesky_solve(ftoc_model_work *w)
{
    ftoc_real (*A)[FTOC_N] = w->M;
    ftoc_real (*L)[FTOC_N] = w->L;
    const ftoc_real *b = w->rhs;
    ftoc_real *x = w->acc;
    int i, j, k;
    for (j = 0; j < FTOC_N; ++j) {
        ftoc_real s = A[j][j];
        ftoc_real d;
        for (k = 0; k < j; ++k) {
            s -= L[j][k] * L[j][k];
        }
        if (!(s > R(0.0))) {
            return 0;
        }
        d = SQRT(s);
        L[j][j] = d;
        for (i = j + 1; i < FTOC_N; ++i) {
            s = A[i][j];
            for (k = 0; k < j; ++k) {
                s -= L[i][k] * L[j][k];
            }
            L[i][j] = s / d;
        }
    }
    for (i = 0; i < FTOC_N; ++i) {
        ftoc_real s = b[i];
        for (k = 0; k < i; ++k) {
            s -= L[i][k] * x[k];
        }
        x[i] = s / L[i][i];
    }
    for (i = FTOC_N - 1; i >= 0; --i) {
        ftoc_real s = x[i];
        for (k = i + 1; k < FTOC_N; ++k) {
            s -= L[k][i] * x[k];
        }
        x[i] = s / L[i][i];
    }
    return 1;
}

int ftoc_nominal_acceleration(ftoc_model_work *w, const ftoc_real q[FTOC_N],
                              const ftoc_real qd[FTOC_N], const ftoc_real tau[FTOC_N],
                              ftoc_real qdd[FTOC_N])
{
    int i, j;
    robot_dynamics(w, q, qd);
    for (i = 0; i < FTOC_N; ++i) {
        ftoc_real s = tau[i] - w->G[i];
        for (j = 0; j < FTOC_N; ++j) {
            s -= w->C[i][j] * qd[j];
        }
        w->rhs[i] = s;
    }
    if (!cholesky_solve(w)) {
        return FTOC_ERR_SINGULAR;
    }
    for (i = 0; i < FTOC_N; ++i) {
        qdd[i] = w->acc[i];
    }
    return FTOC_OK;
}
/*@ end */

/*@ block reference */
/* xd, xd', xd'', xd''' at t into rows 0..3: ftoc.reference.reference_eval (sines) */
static void reference_eval(ftoc_real t, ftoc_real out[4][FTOC_N])
{
    int i, k;
    for (i = 0; i < FTOC_N; ++i) {
        ftoc_real x0 = REF_OFFSET[i];
        ftoc_real x1 = R(0.0);
        ftoc_real x2 = R(0.0);
        ftoc_real x3 = R(0.0);
        for (k = 0; k < REF_TERMS; ++k) {
            const ftoc_real A = REF_AMPLITUDE[i][k];
            const ftoc_real w = REF_OMEGA[i][k];
            const ftoc_real ph = REF_PHASE[i][k];
            const ftoc_real s = SIN(w * t + ph);
            const ftoc_real c = COS(w * t + ph);
            x0 += A * s;
            x1 += A * w * c;
            x2 -= A * w * w * s;
            x3 -= A * w * w * w * c;
        }
        out[0][i] = x0;
        out[1][i] = x1;
        out[2][i] = x2;
        out[3][i] = x3;
    }
}

void ftoc_reference(ftoc_real t, ftoc_real xd[FTOC_N])
{
    ftoc_real out[4][FTOC_N];
    int i;
    reference_eval(t, out);
    for (i = 0; i < FTOC_N; ++i) {
        xd[i] = out[0][i];
    }
}
/*@ end */

/*@ block funnel */
/* el, el', el'', eu, eu', eu'' at t into rows 0..5: ftoc.funnel.funnel_eval (exponential) */
static void funnel_eval(ftoc_real t, ftoc_real out[6][FTOC_N])
{
    ftoc_real lam_last = R(0.0);
    ftoc_real decay = R(0.0);
    int first = 1;
    int side, i;
    for (side = 0; side < 2; ++side) {
        const ftoc_real sgn = side == 0 ? -R(1.0) : R(1.0);
        for (i = 0; i < FTOC_N; ++i) {
            const ftoc_real r0 = FUN_RHO0[side][i];
            const ftoc_real ri = FUN_RHO_INF[side][i];
            const ftoc_real lam = FUN_RATE[side][i];
            ftoc_real ex;
            if (first || lam != lam_last) { /* bounds usually share one rate: one exp */
                decay = EXP(-lam * t);
                lam_last = lam;
                first = 0;
            }
            ex = (r0 - ri) * decay;
            out[3 * side][i] = sgn * (ex + ri);
            out[3 * side + 1][i] = -sgn * lam * ex;
            out[3 * side + 2][i] = sgn * lam * lam * ex;
        }
    }
}
/*@ end */

/*@ block fbcst */
/* x^c = |x|^c sign(x), eq. (3): ftoc.controllers.fbcst.spow */
static ftoc_real spow(ftoc_real x, ftoc_real c)
{
    return x != R(0.0) ? COPYSIGN(POW(FABS(x), c), x) : R(0.0);
}

/* (z, Phi, Psi0) of eqs. (11), (14): ftoc.funnel.transform */
static void transform(ftoc_real e, ftoc_real el, ftoc_real eu, ftoc_real eld, ftoc_real eud,
                      ftoc_real *z, ftoc_real *phi, ftoc_real *psi0)
{
    const ftoc_real a = e - el;
    const ftoc_real b = eu - e;
    *z = R(0.5) * LOG(a / b);
    *phi = R(0.5) * (R(1.0) / a + R(1.0) / b);
    *psi0 = -R(0.5) * (eld / a + eud / b);
}

/* the error kept GUARD times the width inside its bounds: ftoc.funnel.guard_error */
static ftoc_real guard_error(ftoc_real e, ftoc_real el, ftoc_real eu, int *guarded)
{
    const ftoc_real w = GUARD * (eu - el);
    const ftoc_real lo = el + w;
    const ftoc_real hi = eu - w;
    *guarded = 0;
    if (e < lo) {
        *guarded = 1;
        return lo;
    }
    if (e > hi) {
        *guarded = 1;
        return hi;
    }
    return e;
}

/* alpha1 of eq. (29) and its derivative (eq. 30) per joint, with the velocity v; returns the
 * number of guarded joints: ftoc.controllers.fbcst.virtual_control */
static int virtual_control(ftoc_state *s, ftoc_real t, const ftoc_real y[FTOC_N])
{
    const ftoc_real (*ref)[FTOC_N] = (const ftoc_real (*)[FTOC_N])s->ref;
    const ftoc_real (*bnd)[FTOC_N] = (const ftoc_real (*)[FTOC_N])s->bnd;
    const ftoc_real *v = s->v;
    int guarded = 0;
    int i;
    for (i = 0; i < FTOC_N; ++i) {
        const ftoc_real k10 = K10[i];
        const ftoc_real k11 = K11[i];
        const ftoc_real beta = BETA[i];
        const ftoc_real xdd = ref[1][i];
        const ftoc_real el = bnd[0][i];
        const ftoc_real eld = bnd[1][i];
        const ftoc_real eldd = bnd[2][i];
        const ftoc_real eu = bnd[3][i];
        const ftoc_real eud = bnd[4][i];
        const ftoc_real eudd = bnd[5][i];
        int g;
        const ftoc_real e = guard_error(y[i] - ref[0][i], el, eu, &g);
        ftoc_real zi, ph, p0, a, b, az, pz, N, al;
        s->guard[i] = (unsigned char)g;
        if (g) {
            guarded += 1;
        }
        transform(e, el, eu, eld, eud, &zi, &ph, &p0);
        a = e - el;
        b = eu - e;
        az = FABS(zi);
        pz = POW(az, beta);
        N = -k10 * zi - k11 * COPYSIGN(pz, zi) - p0;
        al = xdd + N / ph;
        s->z[i] = zi;
        s->phi[i] = ph;
        s->alpha1[i] = al;
@ALPHA_DOT@
        s->mem[1][1 + i] = al;
    }
    s->mem[1][0] = t;
    return guarded;
}

/* the torque of eq. (30) with M0, C0 = C0(x1, v), G0: ftoc.controllers.fbcst.fbcst_law */
static void fbcst_law(ftoc_state *s, ftoc_real u[FTOC_N])
{
    const ftoc_model_work *w = &s->model;
    int i, j;
    for (i = 0; i < FTOC_N; ++i) {
        const ftoc_real e2 = s->v[i] - s->alpha1[i];
        ftoc_real acc = -s->phi[i] * s->z[i] - K20[i] * e2 - K21[i] * spow(e2, BETA[i]);
        acc += w->G[i];
        for (j = 0; j < FTOC_N; ++j) {
            acc += w->C[i][j] * s->alpha1[j] + w->M[i][j] * s->alphad[j];
        }
        u[i] = acc;
    }
}
/*@ end */

/*@ alpha_analytic */
        {
            const ftoc_real ed = v[i] - xdd;
            const ftoc_real ad = ed - eld;
            const ftoc_real bd = eud - ed;
            const ftoc_real zd = R(0.5) * (ad / a - bd / b);
            const ftoc_real phd = -R(0.5) * (ad / (a * a) + bd / (b * b));
            const ftoc_real p0d = -R(0.5) * (eldd / a - eld * ad / (a * a) + eudd / b
                                             - eud * bd / (b * b));
            /* beta max(|z|, z_reg)^(beta - 1): the regularised derivative of |z|^beta sign(z) */
            const ftoc_real dpow = az >= Z_REG ? pz / az : POW(Z_REG, beta - R(1.0));
            const ftoc_real Nd = -k10 * zd - k11 * beta * dpow * zd - p0d;
            s->alphad[i] = ref[2][i] + (Nd * ph - N * phd) / (ph * ph);
        }
/*@ end */

/*@ alpha_backward */
        (void)a;
        (void)b;
        (void)eldd;
        (void)eudd;
        (void)v;
        /* alpha1' as a backward difference over the last sample (controller.alpha_dot) */
        if (t > s->mem[0][0]) {
            s->alphad[i] = (al - s->mem[0][1 + i]) / (t - s->mem[0][0]);
        } else {
            s->alphad[i] = R(0.0);
        }
/*@ end */

/*@ block bc */
/* BC's torque with M0, C0, G0 at (y, v): ftoc.controllers.bc.bc_law */
static void bc_law(ftoc_state *s, const ftoc_real y[FTOC_N], ftoc_real u[FTOC_N])
{
    const ftoc_model_work *w = &s->model;
    const ftoc_real (*ref)[FTOC_N] = (const ftoc_real (*)[FTOC_N])s->ref;
    int i, j;
    for (i = 0; i < FTOC_N; ++i) {
        const ftoc_real k1 = BC_K1[i];
        const ftoc_real e1 = y[i] - ref[0][i];
        s->alpha1[i] = ref[1][i] - k1 * e1;
        s->alphad[i] = ref[2][i] - k1 * (s->v[i] - ref[1][i]);
    }
    for (i = 0; i < FTOC_N; ++i) {
        const ftoc_real e1 = y[i] - ref[0][i];
        ftoc_real acc = -BC_K2[i] * (s->v[i] - s->alpha1[i]) - e1 + w->G[i];
        for (j = 0; j < FTOC_N; ++j) {
            acc += w->C[i][j] * s->alpha1[j] + w->M[i][j] * s->alphad[j];
        }
        u[i] = acc;
    }
}
/*@ end */

/*@ block ppc */
/* T(xi) = ln((1 + xi) / (1 - xi)): ftoc.controllers.ppc.log_transform */
static ftoc_real log_transform(ftoc_real xi)
{
    return LOG((R(1.0) + xi) / (R(1.0) - xi));
}

/* a normalised error kept within [-lim, lim]: ftoc.controllers.ppc._guard */
static ftoc_real ppc_guard(ftoc_real xi, ftoc_real lim, int *guarded)
{
    if (xi > lim) {
        *guarded = 1;
        return lim;
    }
    if (xi < -lim) {
        *guarded = 1;
        return -lim;
    }
    *guarded = 0;
    return xi;
}

/* PPC's torque; returns the number of guarded joints: ftoc.controllers.ppc.ppc_law */
static int ppc_law(ftoc_state *s, ftoc_real t, const ftoc_real y[FTOC_N], ftoc_real u[FTOC_N])
{
    const ftoc_real (*ref)[FTOC_N] = (const ftoc_real (*)[FTOC_N])s->ref;
    const ftoc_real (*bnd)[FTOC_N] = (const ftoc_real (*)[FTOC_N])s->bnd;
    const ftoc_real lim = R(1.0) - PPC_GUARD;
    int guarded = 0;
    int i;
    for (i = 0; i < FTOC_N; ++i) {
        const ftoc_real el = bnd[0][i];
        const ftoc_real eu = bnd[3][i];
        const ftoc_real e = y[i] - ref[0][i];
        int g1, g2;
        const ftoc_real xi1 = ppc_guard((R(2.0) * e - (eu + el)) / (eu - el), lim, &g1);
        const ftoc_real eps1 = log_transform(xi1);
        const ftoc_real al = -PPC_K1[i] * eps1;
        const ftoc_real r0 = PPC_RHO2_0[i];
        const ftoc_real ri = PPC_RHO2_INF[i];
        const ftoc_real rho2 = (r0 - ri) * EXP(-PPC_L2[i] * t) + ri;
        const ftoc_real xi2 = ppc_guard((s->v[i] - al) / rho2, lim, &g2);
        const int g = g1 || g2;
        s->guard[i] = (unsigned char)g;
        if (g) {
            guarded += 1;
        }
        s->z[i] = eps1;
        s->alpha1[i] = al;
        u[i] = -PPC_K2[i] * log_transform(xi2);
    }
    return guarded;
}
/*@ end */

/*@ block neso */
/* the switching function of eq. (18): ftoc.observers.g_fal */
static ftoc_real g_fal(ftoc_real x, ftoc_real lam, ftoc_real eps)
{
    if (FABS(x) > eps) {
        return R(0.5) * (x + COPYSIGN(POW(FABS(x), lam), x));
    }
    return x;
}

/* the observer's right-hand side (17) into dxh, given M0(y), C0(y, x^2), G0(y) in w; 0 if
 * M0 is not positive definite: ftoc.observers.eso_derivative */
static int eso_derivative(ftoc_model_work *w, const ftoc_real y[FTOC_N],
                          const ftoc_real xh[3 * FTOC_N], const ftoc_real usat[FTOC_N],
                          ftoc_real dxh[3 * FTOC_N])
{
    int i, j, ok;
    for (i = 0; i < FTOC_N; ++i) {
        ftoc_real acc = usat[i] - w->G[i];
        for (j = 0; j < FTOC_N; ++j) {
            acc -= w->C[i][j] * xh[FTOC_N + j];
        }
        w->rhs[i] = acc;
    }
    ok = cholesky_solve(w);
    for (i = 0; i < FTOC_N; ++i) {
        const ftoc_real gam = NESO_GAMMA[i];
        const ftoc_real g = g_fal(y[i] - xh[i], NESO_LAM[i], NESO_EPS[i]);
        dxh[i] = xh[FTOC_N + i] + R(3.0) * gam * g;
        dxh[FTOC_N + i] = w->acc[i] + xh[2 * FTOC_N + i] + R(3.0) * gam * gam * g;
        dxh[2 * FTOC_N + i] = gam * gam * gam * g;
    }
    return ok;
}
/*@ end */

/*@ block disc_model */
/* M0(y), C0(y, x^2), G0(y) with x^2 read from the observer state x: ftoc.discrete._model */
static void disc_model(ftoc_state *s, const ftoc_real y[FTOC_N], const ftoc_real x[3 * FTOC_N])
{
    int i;
    for (i = 0; i < FTOC_N; ++i) {
        s->ov[i] = x[FTOC_N + i];
    }
    robot_dynamics(&s->model, y, s->ov);
}
/*@ end */

/*@ block disc_euler */
/* the NESO over one sample: DISC_RATE forward-Euler substeps; 0 if a nominal mass matrix
 * was not positive definite: ftoc.discrete.neso_step (euler) */
static int neso_step(ftoc_state *s, const ftoc_real y[FTOC_N], const ftoc_real usat[FTOC_N])
{
    ftoc_real *xh = s->xhat;
    ftoc_real *k1 = s->ow[0];
    int st, i;
    for (st = 0; st < DISC_RATE; ++st) {
        if (st != 0) { /* the law left the model at (y, x^2) for the first substep */
            disc_model(s, y, xh);
        }
        if (!eso_derivative(&s->model, y, xh, usat, k1)) {
            return 0;
        }
        for (i = 0; i < 3 * FTOC_N; ++i) {
            xh[i] += DISC_H * k1[i];
        }
    }
    return 1;
}
/*@ end */

/*@ block disc_rk4 */
/* the NESO over one sample: DISC_RATE classical RK4 substeps, the model re-evaluated at each
 * stage (y and u held); 0 if a nominal mass matrix was not positive definite:
 * ftoc.discrete.neso_step (rk4) */
static int neso_step(ftoc_state *s, const ftoc_real y[FTOC_N], const ftoc_real usat[FTOC_N])
{
    ftoc_real *xh = s->xhat;
    ftoc_real *k1 = s->ow[0];
    ftoc_real *k2 = s->ow[1];
    ftoc_real *k3 = s->ow[2];
    ftoc_real *k4 = s->ow[3];
    ftoc_real *xs = s->ow[4];
    const ftoc_real h = DISC_H;
    int st, i;
    for (st = 0; st < DISC_RATE; ++st) {
        if (st != 0) { /* the law left the model at (y, x^2) for the first substep */
            disc_model(s, y, xh);
        }
        if (!eso_derivative(&s->model, y, xh, usat, k1)) {
            return 0;
        }
        for (i = 0; i < 3 * FTOC_N; ++i) {
            xs[i] = xh[i] + R(0.5) * h * k1[i];
        }
        disc_model(s, y, xs);
        if (!eso_derivative(&s->model, y, xs, usat, k2)) {
            return 0;
        }
        for (i = 0; i < 3 * FTOC_N; ++i) {
            xs[i] = xh[i] + R(0.5) * h * k2[i];
        }
        disc_model(s, y, xs);
        if (!eso_derivative(&s->model, y, xs, usat, k3)) {
            return 0;
        }
        for (i = 0; i < 3 * FTOC_N; ++i) {
            xs[i] = xh[i] + h * k3[i];
        }
        disc_model(s, y, xs);
        if (!eso_derivative(&s->model, y, xs, usat, k4)) {
            return 0;
        }
        for (i = 0; i < 3 * FTOC_N; ++i) {
            xh[i] += h / R(6.0) * (k1[i] + R(2.0) * k2[i] + R(2.0) * k3[i] + k4[i]);
        }
    }
    return 1;
}
/*@ end */

/*@ block disc_zoh */
/* eq. (17) of one joint with the model term w held: ftoc.discrete._joint_rhs */
static void joint_rhs(ftoc_real x1, ftoc_real x2, ftoc_real x3, ftoc_real yi, ftoc_real wi,
                      ftoc_real gam, ftoc_real lam, ftoc_real eps, ftoc_real out[3])
{
    const ftoc_real g = g_fal(yi - x1, lam, eps);
    out[0] = x2 + R(3.0) * gam * g;
    out[1] = wi + x3 + R(3.0) * gam * gam * g;
    out[2] = gam * gam * gam * g;
}

/* the NESO over one sample: DISC_RATE exact zero-order-hold substeps of the linear branch,
 * the model term held; a joint in the nonlinear branch takes one RK4 step of its own (17);
 * 0 if a nominal mass matrix was not positive definite: ftoc.discrete.neso_step (zoh) */
static int neso_step(ftoc_state *s, const ftoc_real y[FTOC_N], const ftoc_real usat[FTOC_N])
{
    ftoc_real *xh = s->xhat;
    ftoc_real *k1 = s->ow[0];
    ftoc_real *k2 = s->ow[1];
    ftoc_real *k3 = s->ow[2];
    ftoc_real *k4 = s->ow[3];
    const ftoc_real h = DISC_H;
    int st, i;
    for (st = 0; st < DISC_RATE; ++st) {
        if (st != 0) { /* the law left the model at (y, x^2) for the first substep */
            disc_model(s, y, xh);
        }
        if (!eso_derivative(&s->model, y, xh, usat, k1)) {
            return 0;
        }
        for (i = 0; i < FTOC_N; ++i) { /* acc holds w = F(y, x^2) + H(y) u */
            const ftoc_real x1 = xh[i];
            const ftoc_real x2 = xh[FTOC_N + i];
            const ftoc_real x3 = xh[2 * FTOC_N + i];
            const ftoc_real w = s->model.acc[i];
            const ftoc_real yi = y[i];
            const ftoc_real eps = NESO_EPS[i];
            if (FABS(yi - x1) <= eps) {
                const ftoc_real *P = ZOH_PHI[i];
                xh[i] = (P[0] * x1 + P[1] * x2 + P[2] * x3 + ZOH_GW[i][0] * w
                         + ZOH_GY[i][0] * yi);
                xh[FTOC_N + i] = (P[3] * x1 + P[4] * x2 + P[5] * x3 + ZOH_GW[i][1] * w
                                  + ZOH_GY[i][1] * yi);
                xh[2 * FTOC_N + i] = (P[6] * x1 + P[7] * x2 + P[8] * x3 + ZOH_GW[i][2] * w
                                      + ZOH_GY[i][2] * yi);
            } else {
                const ftoc_real gam = NESO_GAMMA[i];
                const ftoc_real lam = NESO_LAM[i];
                joint_rhs(x1, x2, x3, yi, w, gam, lam, eps, k1);
                joint_rhs(x1 + R(0.5) * h * k1[0], x2 + R(0.5) * h * k1[1],
                          x3 + R(0.5) * h * k1[2], yi, w, gam, lam, eps, k2);
                joint_rhs(x1 + R(0.5) * h * k2[0], x2 + R(0.5) * h * k2[1],
                          x3 + R(0.5) * h * k2[2], yi, w, gam, lam, eps, k3);
                joint_rhs(x1 + h * k3[0], x2 + h * k3[1], x3 + h * k3[2], yi, w, gam, lam,
                          eps, k4);
                xh[i] = x1 + h / R(6.0) * (k1[0] + R(2.0) * k2[0] + R(2.0) * k3[0] + k4[0]);
                xh[FTOC_N + i] = x2 + h / R(6.0) * (k1[1] + R(2.0) * k2[1] + R(2.0) * k3[1]
                                                    + k4[1]);
                xh[2 * FTOC_N + i] = x3 + h / R(6.0) * (k1[2] + R(2.0) * k2[2]
                                                        + R(2.0) * k3[2] + k4[2]);
            }
        }
    }
    return 1;
}
/*@ end */

/*@ block api */
size_t ftoc_state_size(void)
{
    return sizeof(ftoc_state);
}

void ftoc_reset(ftoc_state *s, const ftoc_real q0[FTOC_N])
{
    memset(s, 0, sizeof(*s));
@RESET@
    s->magic = FTOC_MAGIC;
}

const char *ftoc_status_string(int status)
{
    switch (status) {
    case FTOC_OK:
        return "ok";
    case FTOC_GUARDED:
        return "ok, the guard kept an error inside its bounds";
    case FTOC_ERR_INPUT:
        return "non-finite input (t, q or qd), or qd missing: the state is unchanged";
    case FTOC_ERR_NONFINITE:
        return "non-finite command or observer state: reset the controller";
    case FTOC_ERR_SINGULAR:
        return "nominal mass matrix not positive definite: reset the controller";
    case FTOC_ERR_RESET:
        return "the state was not reset (call ftoc_reset first)";
    default:
        return "unknown status";
    }
}

/* t, q (and qd for a full-state law) finite */
static int input_ok(ftoc_real t, const ftoc_real q[FTOC_N], const ftoc_real qd[FTOC_N])
{
    int i;
@INPUT_CHECK@
    if (!ISFINITE(t)) {
        return 0;
    }
    for (i = 0; i < FTOC_N; ++i) {
        if (!ISFINITE(q[i])@QD_CHECK@) {
            return 0;
        }
    }
    return 1;
}

/* a failure: the state keeps it until ftoc_reset, and the command is zero */
static int fail(ftoc_state *s, int status, ftoc_real u[FTOC_N])
{
    int i;
    s->status = status;
    for (i = 0; i < FTOC_N; ++i) {
        u[i] = R(0.0);
    }
    return status;
}

/* one sample: ftoc.loop.sample_and_observe (the controller, its saturation and the
 * observer's step over FTOC_TS), then the computation delay */
int ftoc_step(ftoc_state *s, ftoc_real t, const ftoc_real q[FTOC_N],
              const ftoc_real qd[FTOC_N], ftoc_real u[FTOC_N])
{
    const unsigned slot = (unsigned)(s->steps % (FTOC_DELAY + 1u));
    ftoc_real *ucmd = s->uq[slot];
    ftoc_real *usat = s->sq[slot];
    int guarded = 0;
    int i;
    if (s->magic != FTOC_MAGIC) {
        for (i = 0; i < FTOC_N; ++i) {
            u[i] = R(0.0);
        }
        return FTOC_ERR_RESET;
    }
    if (s->status != FTOC_OK) {
        return fail(s, s->status, u);
    }
    if (!input_ok(t, q, qd)) { /* the state is left as it was */
        for (i = 0; i < FTOC_N; ++i) {
            u[i] = R(0.0);
        }
        return FTOC_ERR_INPUT;
    }
@LAW@
    for (i = 0; i < FTOC_N; ++i) {
        if (!ISFINITE(ucmd[i])) {
            return fail(s, FTOC_ERR_NONFINITE, u);
        }
    }
    /* usat = sat(u), eq. (35): ftoc.plant.saturate */
    for (i = 0; i < FTOC_N; ++i) {
        if (ucmd[i] > UMAX[i]) {
            usat[i] = UMAX[i];
        } else if (ucmd[i] < -UMAX[i]) {
            usat[i] = -UMAX[i];
        } else {
            usat[i] = ucmd[i];
        }
    }
@OBSERVE@
    /* the command of the call FTOC_DELAY calls ago (zero before the first one) */
    if (s->steps + 1u > FTOC_DELAY) {
        const unsigned out = (unsigned)((s->steps - FTOC_DELAY) % (FTOC_DELAY + 1u));
        for (i = 0; i < FTOC_N; ++i) {
            s->u_cmd[i] = s->uq[out][i];
            s->u[i] = s->sq[out][i];
        }
    }
    for (i = 0; i < FTOC_N; ++i) {
        u[i] = s->u[i];
    }
    s->steps += 1u;
    if (guarded > 0) {
        s->guarded_steps += 1u;
        return FTOC_GUARDED;
    }
    return FTOC_OK;
}
/*@ end */
