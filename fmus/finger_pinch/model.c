/*
 * finger_pinch: two planar 2-DOF fingers, three muscles each, pinching an object with two
 * parallel flat faces by rolling contact at hemispherical fingertips (Tahara & Luo, "On
 * Dynamic Control Mechanisms of Musculo-Skeletal System", Sect. 3). See model.toml and
 * docs/models.md for the variables, defaults and their origin.
 *
 * Coordinates s = (q1, q2, z) in R^7, q_i = (q_i1, q_i2), z = (x, y, theta); horizontal plane.
 *   O1 = B1 + L11 (cos q11, sin q11) + L12 (cos(q11+q12), sin(q11+q12))          finger 1, right
 *   O2 = B2 + L21 (-cos q21, sin q21) + L22 (-cos(q21+q22), sin(q21+q22))        finger 2, mirrored
 *   n = (cos theta, sin theta), t = (-sin theta, cos theta), p = (x, y)
 * Constraints (gap convention: Q_i > 0 would be a gap, so f_i > 0 pushes):
 *   Q1 = (O1 - p).n - r1 - d1,  Q2 = (p - O2).n - r2 - d2                       (46) [R]
 *   Y_i = (p - O_i).t
 *   R1 = Y1 - n01 - r1 (pi + theta - q11 - q12),  R2 = Y2 - n02 - r2 (pi - theta - q21 - q22)   (47)
 * Dynamics with multipliers mu = (f1, f2, lambda1, lambda2), A = dC/ds, C = (Q1, Q2, R1, R2):
 *   Ms s'' = b + A^T mu,  b = (W1 F1 - C1(q1, q1'), W2 F2 - C2(q2, q2'), 0, 0, 0)
 *   A s'' = -c(s, s') - 2 alpha_b A s' - beta_b^2 C      (index reduction + Baumgarte)
 *   => (A Ms^-1 A^T) mu = -c - 2 alpha_b A s' - beta_b^2 C - A Ms^-1 b,  c = s'^T (d2C/ds2) s'
 * H_i, C_i are those of a two-link arm (as fmus/muscle_arm); the mirrored finger 2 has the same
 * kinetic energy in its own angles. Muscles: ldot_i = W_i^T q_i' (43), tau_i = W_i F_i (44),
 * F from the simplified model (8) or the Hill model (57)/(58), as in muscle_arm.
 */

#define NMUS 6

/* moment arms: [finger][joint][muscle] */
static const int VR_W[2][2][3] = {{{VR_W11_1, VR_W11_2, VR_W11_3}, {VR_W12_1, VR_W12_2, VR_W12_3}},
                                  {{VR_W21_1, VR_W21_2, VR_W21_3}, {VR_W22_1, VR_W22_2, VR_W22_3}}};
static const int VR_LINK[2][8] = {{VR_L11, VR_L12, VR_Lg11, VR_Lg12, VR_m11, VR_m12, VR_I11, VR_I12},
                                  {VR_L21, VR_L22, VR_Lg21, VR_Lg22, VR_m21, VR_m22, VR_I21, VR_I22}};

static double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* tension of muscle k (0-based) for input u and contraction velocity v; *visc = its viscous coefficient */
static double muscle_force(const double *r, int k, double u, double v, double *visc) {
    double f;
    if (R(muscle_model) == 0.0) {
        const double abar = clamp(u, 0.0, RI(abar_max, k));
        *visc = abar * RI(b, k) + RI(b0, k);
        f = abar - *visc * v;
    } else {
        const double f0 = RI(fm0, k);
        const double alpha = clamp(u / f0, 0.0, 1.0);
        const double bh = 0.9 * RI(l0, k), abar = alpha * f0;
        /* (58): F = p abar - (abar c + c0) v, p = bh/(bh + |v|), c = 0.25/(bh+|v|) or 2.25/(bh+|v|) */
        const double den = bh + fabs(v);
        const double c = (v >= 0.0 ? 0.25 : 2.25) / den;
        *visc = abar * c + RI(b0, k);
        f = abar * bh / den - *visc * v;
    }
    if (R(tension_only) != 0.0 && f < 0.0) f = 0.0;
    return f;
}

/* finger kinematics: tip centre O, Jacobian J (dO/dq), and centripetal acceleration a = Jdot q' */
typedef struct {
    double O[2], J[2][2], a[2];
} Tip;

static void finger_tip(const double *r, int i, double q1, double q2, double w1, double w2, Tip *tp) {
    const double L1 = r[VR_LINK[i][0]], L2 = r[VR_LINK[i][1]];
    const double sg = i == 0 ? 1.0 : -1.0; /* finger 2 is the mirror image: x -> -x */
    const double bx = i == 0 ? R(bx1) : R(bx2), by = i == 0 ? R(by1) : R(by2);
    const double c1 = cos(q1), s1 = sin(q1), c12 = cos(q1 + q2), s12 = sin(q1 + q2), w12 = w1 + w2;
    tp->O[0] = bx + sg * (L1 * c1 + L2 * c12);
    tp->O[1] = by + L1 * s1 + L2 * s12;
    tp->J[0][0] = sg * (-L1 * s1 - L2 * s12);
    tp->J[0][1] = sg * (-L2 * s12);
    tp->J[1][0] = L1 * c1 + L2 * c12;
    tp->J[1][1] = L2 * c12;
    tp->a[0] = sg * (-L1 * c1 * w1 * w1 - L2 * c12 * w12 * w12);
    tp->a[1] = -L1 * s1 * w1 * w1 - L2 * s12 * w12 * w12;
}

/* inertia matrix and Coriolis/centrifugal vector C q' of finger i */
static void finger_inertia(const double *r, int i, double q2, double w1, double w2, double H[3], double cv[2]) {
    const double L1 = r[VR_LINK[i][0]], Lg1 = r[VR_LINK[i][2]], Lg2 = r[VR_LINK[i][3]];
    const double M1 = r[VR_LINK[i][4]], M2 = r[VR_LINK[i][5]], I1 = r[VR_LINK[i][6]], I2 = r[VR_LINK[i][7]];
    const double a = M2 * L1 * Lg2, h = a * sin(q2), c2 = cos(q2);
    H[2] = I2 + M2 * Lg2 * Lg2;                                   /* H22 */
    H[1] = H[2] + a * c2;                                         /* H12 */
    H[0] = I1 + M1 * Lg1 * Lg1 + M2 * L1 * L1 + H[2] + 2.0 * a * c2; /* H11 */
    cv[0] = -h * (2.0 * w1 * w2 + w2 * w2);
    cv[1] = h * w1 * w1;
}

/* everything one evaluation of the constrained dynamics gives */
typedef struct {
    double acc[7];                  /* s'' */
    double mu[4];                   /* f1, f2, lambda1, lambda2 */
    double C[4], Cdot[4];           /* constraint residuals and their rates */
    double Y[2];
    Tip tip[2];
    double ldot[NMUS], F[NMUS];
    double P, P_damp, E;
} Dyn;

static double dot2(const double a[2], const double b[2]) { return a[0] * b[0] + a[1] * b[1]; }

/* solve the symmetric positive definite 4x4 system S m = g in place (Cholesky); 0 if singular */
static int solve4(double S[4][4], double g[4]) {
    double Lc[4][4] = {{0}};
    int i, j, k;
    for (i = 0; i < 4; i++) {
        for (j = 0; j <= i; j++) {
            double s = S[i][j];
            for (k = 0; k < j; k++) s -= Lc[i][k] * Lc[j][k];
            if (i == j) {
                if (!(s > 0.0)) return 0;
                Lc[i][i] = sqrt(s);
            } else {
                Lc[i][j] = s / Lc[j][j];
            }
        }
    }
    for (i = 0; i < 4; i++) {
        double s = g[i];
        for (k = 0; k < i; k++) s -= Lc[i][k] * g[k];
        g[i] = s / Lc[i][i];
    }
    for (i = 3; i >= 0; i--) {
        double s = g[i];
        for (k = i + 1; k < 4; k++) s -= Lc[k][i] * g[k];
        g[i] = s / Lc[i][i];
    }
    return 1;
}

/* s = (q11, q12, q21, q22, x, y, theta), w = s' */
static void dynamics(const double *r, const double s[7], const double w[7], Dyn *D) {
    const double th = s[6], wt = w[6];
    const double n[2] = {cos(th), sin(th)}, tv[2] = {-sin(th), cos(th)};
    const double p[2] = {s[4], s[5]}, pd[2] = {w[4], w[5]};
    const double rr[2] = {R(r1), R(r2)}, dd[2] = {R(d1), R(d2)}, n0[2] = {R(n01), R(n02)};
    double A[4][7] = {{0}}, cc[4], Hm[2][3], Minv[7][7] = {{0}}, bvec[7], MinvAT[7][4], S[4][4], g[4];
    int i, j, k;
    D->P = D->P_damp = 0.0;
    D->E = 0.5 * (R(m_obj) * (pd[0] * pd[0] + pd[1] * pd[1]) + R(I_obj) * wt * wt);
    for (i = 0; i < 2; i++) {
        const double q1 = s[2 * i], q2 = s[2 * i + 1], w1 = w[2 * i], w2 = w[2 * i + 1];
        const double sg = i == 0 ? 1.0 : -1.0; /* side of the object: +n (finger 1) or -n (finger 2) */
        const double sgn_th = i == 0 ? 1.0 : -1.0; /* (-1)^(i-1) of (47) */
        double cv[2], tau[2] = {0.0, 0.0}, Od[2], rel[2], reld[2], det, Jn[2], Jt[2];
        Tip *tp = &D->tip[i];
        finger_tip(r, i, q1, q2, w1, w2, tp);
        finger_inertia(r, i, q2, w1, w2, Hm[i], cv);
        /* muscles */
        for (k = 0; k < 3; k++) {
            const int m = 3 * i + k;
            const double wj1 = r[VR_W[i][0][k]], wj2 = r[VR_W[i][1][k]];
            double visc;
            D->ldot[m] = wj1 * w1 + wj2 * w2;
            D->F[m] = muscle_force(r, m, RI(u, m), D->ldot[m], &visc);
            tau[0] += wj1 * D->F[m];
            tau[1] += wj2 * D->F[m];
            D->P += D->F[m] * D->ldot[m];
            D->P_damp += visc * D->ldot[m] * D->ldot[m];
        }
        bvec[2 * i] = tau[0] - cv[0];
        bvec[2 * i + 1] = tau[1] - cv[1];
        D->E += 0.5 * (Hm[i][0] * w1 * w1 + 2.0 * Hm[i][1] * w1 * w2 + Hm[i][2] * w2 * w2);
        det = Hm[i][0] * Hm[i][2] - Hm[i][1] * Hm[i][1];
        Minv[2 * i][2 * i] = Hm[i][2] / det;
        Minv[2 * i][2 * i + 1] = Minv[2 * i + 1][2 * i] = -Hm[i][1] / det;
        Minv[2 * i + 1][2 * i + 1] = Hm[i][0] / det;
        /* geometry: rel = O_i - p, Od = O_i' */
        Od[0] = tp->J[0][0] * w1 + tp->J[0][1] * w2;
        Od[1] = tp->J[1][0] * w1 + tp->J[1][1] * w2;
        rel[0] = tp->O[0] - p[0];
        rel[1] = tp->O[1] - p[1];
        reld[0] = Od[0] - pd[0];
        reld[1] = Od[1] - pd[1];
        for (j = 0; j < 2; j++) {
            Jn[j] = tp->J[0][j] * n[0] + tp->J[1][j] * n[1];
            Jt[j] = tp->J[0][j] * tv[0] + tp->J[1][j] * tv[1];
        }
        /* normal: Q_i = sg (O_i - p).n - r_i - d_i */
        D->C[i] = sg * dot2(rel, n) - rr[i] - dd[i];
        A[i][2 * i] = sg * Jn[0];
        A[i][2 * i + 1] = sg * Jn[1];
        A[i][4] = -sg * n[0];
        A[i][5] = -sg * n[1];
        A[i][6] = sg * dot2(rel, tv);
        cc[i] = sg * (dot2(tp->a, n) + 2.0 * dot2(reld, tv) * wt - dot2(rel, n) * wt * wt);
        /* rolling: R_i = Y_i - n0_i - r_i (pi + (-1)^(i-1) theta - q_i1 - q_i2), Y_i = -(O_i - p).t */
        D->Y[i] = -dot2(rel, tv);
        D->C[2 + i] = D->Y[i] - n0[i] - rr[i] * (3.14159265358979323846 + sgn_th * th - q1 - q2);
        A[2 + i][2 * i] = -Jt[0] + rr[i];
        A[2 + i][2 * i + 1] = -Jt[1] + rr[i];
        A[2 + i][4] = tv[0];
        A[2 + i][5] = tv[1];
        A[2 + i][6] = dot2(rel, n) - sgn_th * rr[i];
        /* d2/dt2 of -(O - p).t with t' = -n theta': -(a.t) + 2 (O' - p').n theta' + (O - p).t theta'^2 */
        cc[2 + i] = -dot2(tp->a, tv) + 2.0 * dot2(reld, n) * wt + dot2(rel, tv) * wt * wt;
    }
    bvec[4] = bvec[5] = bvec[6] = 0.0;
    Minv[4][4] = Minv[5][5] = 1.0 / R(m_obj);
    Minv[6][6] = 1.0 / R(I_obj);
    for (i = 0; i < 4; i++) {
        D->Cdot[i] = 0.0;
        for (j = 0; j < 7; j++) D->Cdot[i] += A[i][j] * w[j];
    }
    for (j = 0; j < 7; j++)
        for (i = 0; i < 4; i++) {
            MinvAT[j][i] = 0.0;
            for (k = 0; k < 7; k++) MinvAT[j][i] += Minv[j][k] * A[i][k];
        }
    for (i = 0; i < 4; i++) {
        double amb = 0.0;
        for (k = 0; k < 7; k++) {
            double mb = 0.0;
            int l;
            for (l = 0; l < 7; l++) mb += Minv[k][l] * bvec[l];
            amb += A[i][k] * mb;
        }
        for (j = 0; j < 4; j++) {
            S[i][j] = 0.0;
            for (k = 0; k < 7; k++) S[i][j] += A[i][k] * MinvAT[k][j];
        }
        g[i] = -cc[i] - 2.0 * R(alpha_b) * D->Cdot[i] - R(beta_b) * R(beta_b) * D->C[i] - amb;
    }
    if (!solve4(S, g)) { /* a singular contact (never at a valid start): NaN, caught by the glue */
        for (i = 0; i < 4; i++) g[i] = NAN;
    }
    for (i = 0; i < 4; i++) D->mu[i] = g[i];
    for (j = 0; j < 7; j++) {
        double f = bvec[j];
        for (i = 0; i < 4; i++) f += A[i][j] * D->mu[i];
        bvec[j] = f;
    }
    for (j = 0; j < 7; j++) {
        D->acc[j] = 0.0;
        for (k = 0; k < 7; k++) D->acc[j] += Minv[j][k] * bvec[k];
    }
}

static void model_derivatives(double t, const double *r, const double *x, double *dx) {
    const double s[7] = {X(q11), X(q12), X(q21), X(q22), X(x), X(y), X(theta)};
    const double w[7] = {X(dq11), X(dq12), X(dq21), X(dq22), X(dx), X(dy), X(dtheta)};
    Dyn D;
    (void)t;
    dynamics(r, s, w, &D);
    DX(q11) = w[0];
    DX(q12) = w[1];
    DX(q21) = w[2];
    DX(q22) = w[3];
    DX(x) = w[4];
    DX(y) = w[5];
    DX(theta) = w[6];
    DX(dq11) = D.acc[0];
    DX(dq12) = D.acc[1];
    DX(dq21) = D.acc[2];
    DX(dq22) = D.acc[3];
    DX(dx) = D.acc[4];
    DX(dy) = D.acc[5];
    DX(dtheta) = D.acc[6];
}

static void model_outputs(double t, double *r) {
    const double s[7] = {R(q11), R(q12), R(q21), R(q22), R(x), R(y), R(theta)};
    const double w[7] = {R(dq11), R(dq12), R(dq21), R(dq22), R(dx), R(dy), R(dtheta)};
    Dyn D;
    int k;
    (void)t;
    dynamics(r, s, w, &D);
    R(f1) = D.mu[0];
    R(f2) = D.mu[1];
    R(lam1) = D.mu[2];
    R(lam2) = D.mu[3];
    R(Y1) = D.Y[0];
    R(Y2) = D.Y[1];
    R(x01) = D.tip[0].O[0];
    R(y01) = D.tip[0].O[1];
    R(x02) = D.tip[1].O[0];
    R(y02) = D.tip[1].O[1];
    R(Q1) = D.C[0];
    R(Q2) = D.C[1];
    R(R1) = D.C[2];
    R(R2) = D.C[3];
    R(dQ1) = D.Cdot[0];
    R(dQ2) = D.Cdot[1];
    R(dR1) = D.Cdot[2];
    R(dR2) = D.Cdot[3];
    R(E) = D.E;
    R(P) = D.P;
    R(P_damp) = D.P_damp;
    for (k = 0; k < NMUS; k++) {
        RI(ldot, k) = D.ldot[k];
        RI(F, k) = D.F[k];
    }
}

static int is_switch(double v) { return v == 0.0 || v == 1.0; }

static int model_check(const double *r, char *msg, size_t len) {
    static const char *const LINK_NAME[8] = {"L%d1", "L%d2", "Lg%d1", "Lg%d2", "m%d1", "m%d2", "I%d1", "I%d2"};
    const double s[7] = {R(q11), R(q12), R(q21), R(q22), R(x), R(y), R(theta)};
    const double w[7] = {R(dq11), R(dq12), R(dq21), R(dq22), R(dx), R(dy), R(dtheta)};
    const double rr[2] = {R(r1), R(r2)}, n0[2] = {R(n01), R(n02)};
    Dyn D;
    char name[16];
    int i, j, k;
    REQUIRE(is_switch(R(muscle_model)), "muscle_model = %g must be 0 (simplified (8)) or 1 (Hill (57)/(58))",
            R(muscle_model));
    REQUIRE(is_switch(R(tension_only)), "tension_only = %g must be 0 or 1", R(tension_only));
    for (i = 0; i < 2; i++) {
        for (j = 0; j < 8; j++) {
            const double v = r[VR_LINK[i][j]];
            snprintf(name, sizeof(name), LINK_NAME[j], i + 1);
            /* lengths and masses > 0; centre-of-mass distances and inertias >= 0 */
            if (j == 0 || j == 1 || j == 4 || j == 5) {
                REQUIRE(v > 0.0, "%s = %g must be > 0 (finger %d)", name, v, i + 1);
            } else {
                REQUIRE(v >= 0.0, "%s = %g must be >= 0 (finger %d)", name, v, i + 1);
            }
        }
        {
            double H[3], cv[2], c2;
            for (c2 = -1.0; c2 <= 1.0; c2 += 2.0) {
                finger_inertia(r, i, acos(c2), 0.0, 0.0, H, cv);
                REQUIRE(H[0] * H[2] - H[1] * H[1] > 0.0, "the inertia matrix of finger %d is singular; give I%d1, "
                        "I%d2 or Lg%d2 a positive value", i + 1, i + 1, i + 1, i + 1);
            }
        }
    }
    REQUIRE(R(r1) > 0.0, "r1 = %g m (tip radius of finger 1) must be > 0", R(r1));
    REQUIRE(R(r2) > 0.0, "r2 = %g m (tip radius of finger 2) must be > 0", R(r2));
    REQUIRE(R(d1) > 0.0, "d1 = %g m (half thickness of the object at finger 1) must be > 0", R(d1));
    REQUIRE(R(d2) > 0.0, "d2 = %g m (half thickness of the object at finger 2) must be > 0", R(d2));
    REQUIRE(R(m_obj) > 0.0, "m_obj = %g kg must be > 0", R(m_obj));
    REQUIRE(R(I_obj) > 0.0, "I_obj = %g kg.m2 must be > 0", R(I_obj));
    REQUIRE(R(alpha_b) >= 0.0, "alpha_b = %g 1/s must be >= 0", R(alpha_b));
    REQUIRE(R(beta_b) >= 0.0, "beta_b = %g 1/s must be >= 0", R(beta_b));
    REQUIRE(R(contact_tol) > 0.0, "contact_tol = %g m must be > 0", R(contact_tol));
    for (k = 0; k < NMUS; k++) {
        REQUIRE(RI(b, k) >= 0.0, "b[%d] = %g s/m must be >= 0", k + 1, RI(b, k));
        REQUIRE(RI(b0, k) >= 0.0, "b0[%d] = %g N.s/m must be >= 0", k + 1, RI(b0, k));
        REQUIRE(RI(abar_max, k) >= 0.0, "abar_max[%d] = %g N must be >= 0", k + 1, RI(abar_max, k));
        REQUIRE(RI(fm0, k) > 0.0, "fm0[%d] = %g N must be > 0", k + 1, RI(fm0, k));
        REQUIRE(RI(l0, k) > 0.0, "l0[%d] = %g m must be > 0", k + 1, RI(l0, k));
    }
    for (i = 0; i < 2; i++) { /* W_i must have rank 2: det of W_i W_i^T */
        double s11 = 0.0, s12 = 0.0, s22 = 0.0;
        for (k = 0; k < 3; k++) {
            const double a = r[VR_W[i][0][k]], b2 = r[VR_W[i][1][k]];
            s11 += a * a;
            s12 += a * b2;
            s22 += b2 * b2;
        }
        REQUIRE(s11 * s22 - s12 * s12 > 1e-12 * (s11 + s22) * (s11 + s22),
                "the moment-arm matrix W_%d (W%d1[1..3], W%d2[1..3]) has rank < 2: its muscles cannot produce "
                "every joint torque", i + 1, i + 1, i + 1);
    }
    dynamics(r, s, w, &D);
    for (i = 0; i < 2; i++) {
        REQUIRE(fabs(D.C[i]) <= R(contact_tol),
                "finger %d does not touch the object at the start: Q%d = %g m (tip centre (%g, %g), object (%g, %g, "
                "%g rad)); choose start values with Q%d = 0 (contact_tol = %g m)", i + 1, i + 1, D.C[i],
                D.tip[i].O[0], D.tip[i].O[1], R(x), R(y), R(theta), i + 1, R(contact_tol));
        REQUIRE(fabs(D.C[2 + i]) <= R(contact_tol),
                "the rolling constraint of finger %d is violated at the start: R%d = %g m; set n0%d = %.17g m "
                "(contact_tol = %g m)", i + 1, i + 1, D.C[2 + i], i + 1, n0[i] + D.C[2 + i], R(contact_tol));
        (void)rr;
    }
    for (i = 0; i < 4; i++)
        REQUIRE(isfinite(D.mu[i]), "the contact constraints are singular at the start posture (the constraint "
                "Jacobian has rank < 4)");
    return 0;
}
