/*
 * muscle_arm: planar two-link arm driven by six muscles (Tahara & Luo, "On Dynamic
 * Control Mechanisms of Musculo-Skeletal System", Sect. 2 and the Hill model (56)-(58)
 * of Sect. 3). See model.toml and docs for the
 * variables, defaults and their origin.
 *
 *   H(q) q'' + C(q, q') q' + G(q) = tau = W(q) F                  (11), (18)
 *   ldot = W(q)^T q'   (contraction velocity, > 0 when shortening)  (2), Q = W^T
 *
 * H, C, G are those of a two-link arm with centres of mass Lg1, Lg2 and
 * inertias I1, I2 about them (as fmus/arm2, with Tahara's names):
 *   H11 = I1 + I2 + M1 Lg1^2 + M2 (L1^2 + Lg2^2 + 2 L1 Lg2 cos q2)
 *   H12 = I2 + M2 (Lg2^2 + L1 Lg2 cos q2),  H22 = I2 + M2 Lg2^2
 *   C q' = [-h (2 q1' q2' + q2'^2), h q1'^2],  h = M2 L1 Lg2 sin q2
 *   G = g [ (M1 Lg1 + M2 L1) cos q1 + M2 Lg2 cos(q1+q2),  M2 Lg2 cos(q1+q2) ]  (= Z(q) Theta, (19))
 *
 * Moment arms (parameter geometry):
 *   0: W = [W1; W2] constant; l_i = l0_i - sum_j W_ji (q_j - q_rest_j).
 *   1: each muscle is a straight line from point A_i to point B_i, each fixed
 *      in one body (trunk, link 1 or link 2). l_i = |B_i - A_i| and
 *      W_ji = -d l_i / d q_j = -u_i . (dB_i/dq_j - dA_i/dq_j), u_i = (B_i - A_i)/l_i,
 *      where a point P of a body distal to joint j moves as dP/dq_j = z x (P - O_j)
 *      (O_1 = shoulder, O_2 = elbow). tau = W F is then the virtual work of the
 *      tensions, so q'^T tau = ldot^T F holds identically.
 *
 * Muscle force (parameter muscle_model), with v = ldot_i:
 *   0 (simplified, (8)/(10)): abar = sat(u, 0, abar_max); F = abar - (abar b + b0) v
 *   1 (Hill, (57) - b0 v = (58)): alpha = sat(u / fm0, 0, 1), a = 0.25 fm0, bh = 0.9 l0,
 *      v >= 0: F = alpha (bh fm0 - a v) / (|v| + bh)
 *      v <  0: F = alpha (bh fm0 - (2 fm0 + a) v) / (|v| + bh)
 *      then F -= b0 v  (both branches give alpha fm0 at v = 0 with the same slope)
 *   tension_only = 1: F = max(F, 0).
 */

#define NMUS 6

static const int VR_U[NMUS] = {VR_u_1, VR_u_2, VR_u_3, VR_u_4, VR_u_5, VR_u_6};
static const int VR_W1[NMUS] = {VR_W1_1, VR_W1_2, VR_W1_3, VR_W1_4, VR_W1_5, VR_W1_6};
static const int VR_W2[NMUS] = {VR_W2_1, VR_W2_2, VR_W2_3, VR_W2_4, VR_W2_5, VR_W2_6};
static const int VR_L0[NMUS] = {VR_l0_1, VR_l0_2, VR_l0_3, VR_l0_4, VR_l0_5, VR_l0_6};

/* bodies a point can be fixed in, with the origin of its coordinates */
enum { TRUNK = 0, LINK1_AT_SHOULDER = 1, LINK1_AT_ELBOW = 2, LINK2_AT_ELBOW = 3 };

/* per muscle: body and coordinates (value references of x, y) of the origin A and the insertion B */
static const int MUSCLE_BODY[NMUS][2] = {
    {TRUNK, LINK1_AT_SHOULDER}, {TRUNK, LINK1_AT_SHOULDER},        /* 1, 2: shoulder */
    {LINK1_AT_ELBOW, LINK2_AT_ELBOW}, {LINK1_AT_ELBOW, LINK2_AT_ELBOW}, /* 3, 4: elbow */
    {TRUNK, LINK2_AT_ELBOW}, {TRUNK, LINK2_AT_ELBOW}};             /* 5, 6: biarticular */
static const int MUSCLE_POINT[NMUS][4] = {
    {VR_a1x, VR_a1y, VR_b1x, VR_b1y},     {VR_a2x, VR_a2y, VR_b2x, VR_b2y},
    {VR_a3x, VR_a3y, VR_b3x, VR_b3y},     {VR_a4x, VR_a4y, VR_b4x, VR_b4y},
    {VR_a51x, VR_a51y, VR_a52x, VR_a52y}, {VR_a61x, VR_a61y, VR_a62x, VR_a62y}};

/* world position p of a body point (px, py) and its derivatives dp1 = dp/dq1, dp2 = dp/dq2 */
static void body_point(const double *r, int body, double px, double py, double q1, double q2, double p[2],
                       double dp1[2], double dp2[2]) {
    const double c1 = cos(q1), s1 = sin(q1);
    const double ex = R(L1) * c1, ey = R(L1) * s1; /* elbow */
    double c = 1.0, s = 0.0, ox = 0.0, oy = 0.0;
    if (body == LINK1_AT_SHOULDER || body == LINK1_AT_ELBOW) {
        c = c1;
        s = s1;
    } else if (body == LINK2_AT_ELBOW) {
        c = cos(q1 + q2);
        s = sin(q1 + q2);
    }
    if (body == LINK1_AT_ELBOW || body == LINK2_AT_ELBOW) {
        ox = ex;
        oy = ey;
    }
    p[0] = ox + c * px - s * py;
    p[1] = oy + s * px + c * py;
    /* z x (p - O): rotation about the shoulder moves every point not on the trunk */
    dp1[0] = body == TRUNK ? 0.0 : -p[1];
    dp1[1] = body == TRUNK ? 0.0 : p[0];
    /* rotation about the elbow moves the points of link 2 only */
    dp2[0] = body == LINK2_AT_ELBOW ? -(p[1] - ey) : 0.0;
    dp2[1] = body == LINK2_AT_ELBOW ? (p[0] - ex) : 0.0;
}

/* muscle lengths l and moment-arm matrix W (row j = joint j) at posture (q1, q2) */
static void muscle_geometry(const double *r, double q1, double q2, double l[NMUS], double W[2][NMUS]) {
    int i;
    if (R(geometry) == 0.0) {
        for (i = 0; i < NMUS; i++) {
            W[0][i] = r[VR_W1[i]];
            W[1][i] = r[VR_W2[i]];
            l[i] = r[VR_L0[i]] - W[0][i] * (q1 - R(q1_rest)) - W[1][i] * (q2 - R(q2_rest));
        }
        return;
    }
    for (i = 0; i < NMUS; i++) {
        const int *vr = MUSCLE_POINT[i];
        double a[2], da1[2], da2[2], b[2], db1[2], db2[2], dx, dy, len;
        body_point(r, MUSCLE_BODY[i][0], r[vr[0]], r[vr[1]], q1, q2, a, da1, da2);
        body_point(r, MUSCLE_BODY[i][1], r[vr[2]], r[vr[3]], q1, q2, b, db1, db2);
        dx = b[0] - a[0];
        dy = b[1] - a[1];
        len = sqrt(dx * dx + dy * dy);
        l[i] = len;
        /* W = -(dl/dq)^T; a zero length (checked at the start) gives NaN, caught by the glue */
        W[0][i] = -(dx * (db1[0] - da1[0]) + dy * (db1[1] - da1[1])) / len;
        W[1][i] = -(dx * (db2[0] - da2[0]) + dy * (db2[1] - da2[1])) / len;
    }
}

static double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* tension of muscle i for input u and contraction velocity v */
static double muscle_force(const double *r, int i, double u, double v) {
    double f;
    if (R(muscle_model) == 0.0) {
        const double abar = clamp(u, 0.0, RI(abar_max, i));
        f = abar - (abar * RI(b, i) + RI(b0, i)) * v;
    } else {
        const double f0 = RI(fm0, i);
        const double alpha = clamp(u / f0, 0.0, 1.0);
        const double a = 0.25 * f0, bh = 0.9 * r[VR_L0[i]];
        if (v >= 0.0)
            f = alpha * (bh * f0 - a * v) / (v + bh);
        else
            f = alpha * (bh * f0 - (2.0 * f0 + a) * v) / (-v + bh);
        f -= RI(b0, i) * v;
    }
    if (R(tension_only) != 0.0 && f < 0.0) f = 0.0;
    return f;
}

/* inertia matrix entries at cos q2 = c2 */
static void arm_inertia(const double *r, double c2, double *h11, double *h12, double *h22) {
    const double a = R(M2) * R(L1) * R(Lg2);
    *h22 = R(I2) + R(M2) * R(Lg2) * R(Lg2);
    *h12 = *h22 + a * c2;
    *h11 = R(I1) + R(M1) * R(Lg1) * R(Lg1) + R(M2) * R(L1) * R(L1) + *h22 + 2.0 * a * c2;
}

/* joint torques tau = W F, with the lengths, contraction velocities and forces on the way */
static void muscle_torques(const double *r, double q1, double q2, double w1, double w2, double l[NMUS],
                           double ldot[NMUS], double F[NMUS], double tau[2]) {
    double W[2][NMUS];
    int i;
    muscle_geometry(r, q1, q2, l, W);
    tau[0] = tau[1] = 0.0;
    for (i = 0; i < NMUS; i++) {
        ldot[i] = W[0][i] * w1 + W[1][i] * w2;
        F[i] = muscle_force(r, i, r[VR_U[i]], ldot[i]);
        tau[0] += W[0][i] * F[i];
        tau[1] += W[1][i] * F[i];
    }
}

static void model_derivatives(double t, const double *r, const double *x, double *dx) {
    const double q1 = X(q1), q2 = X(q2), w1 = X(dq1), w2 = X(dq2);
    const double c12 = cos(q1 + q2);
    const double h = R(M2) * R(L1) * R(Lg2) * sin(q2);
    double l[NMUS], ldot[NMUS], F[NMUS], tau[2], h11, h12, h22, b1, b2, det;
    (void)t;
    muscle_torques(r, q1, q2, w1, w2, l, ldot, F, tau);
    arm_inertia(r, cos(q2), &h11, &h12, &h22);
    b1 = tau[0] + h * (2.0 * w1 * w2 + w2 * w2) - R(g) * ((R(M1) * R(Lg1) + R(M2) * R(L1)) * cos(q1) + R(M2) * R(Lg2) * c12);
    b2 = tau[1] - h * w1 * w1 - R(g) * R(M2) * R(Lg2) * c12;
    det = h11 * h22 - h12 * h12;
    DX(q1) = w1;
    DX(q2) = w2;
    DX(dq1) = (h22 * b1 - h12 * b2) / det;
    DX(dq2) = (h11 * b2 - h12 * b1) / det;
}

static void model_outputs(double t, double *r) {
    const double q1 = R(q1), q2 = R(q2), w1 = R(dq1), w2 = R(dq2);
    const double c1 = cos(q1), s1 = sin(q1), c12 = cos(q1 + q2), s12 = sin(q1 + q2);
    double l[NMUS], ldot[NMUS], F[NMUS], tau[2], h11, h12, h22;
    int i;
    (void)t;
    muscle_torques(r, q1, q2, w1, w2, l, ldot, F, tau);
    for (i = 0; i < NMUS; i++) {
        RI(l, i) = l[i];
        RI(ldot, i) = ldot[i];
        RI(F, i) = F[i];
    }
    R(tau1) = tau[0];
    R(tau2) = tau[1];
    R(x) = R(L1) * c1 + R(L2) * c12;
    R(y) = R(L1) * s1 + R(L2) * s12;
    R(dx) = -(R(L1) * s1 + R(L2) * s12) * w1 - R(L2) * s12 * w2; /* J(q) q', eq. (7) */
    R(dy) = (R(L1) * c1 + R(L2) * c12) * w1 + R(L2) * c12 * w2;
    arm_inertia(r, cos(q2), &h11, &h12, &h22);
    R(K) = 0.5 * (h11 * w1 * w1 + 2.0 * h12 * w1 * w2 + h22 * w2 * w2);
    /* P - P_min, P_min = -g (M1 Lg1 + M2 L1 + M2 Lg2) hanging straight down */
    R(V) = R(K) + R(g) * ((R(M1) * R(Lg1) + R(M2) * R(L1)) * (1.0 + s1) + R(M2) * R(Lg2) * (1.0 + s12));
}

static int is_switch(double v) { return v == 0.0 || v == 1.0; }

static int model_check(const double *r, char *msg, size_t len) {
    static const char *const MUSCLE_NAME[NMUS] = {"shoulder flexor", "shoulder extensor", "elbow flexor",
                                                  "elbow extensor", "biarticular flexor", "biarticular extensor"};
    double l[NMUS], W[2][NMUS], h11, h12, h22, c2, s11 = 0.0, s12 = 0.0, s22 = 0.0, tr, det, smin, smax;
    int i;
    REQUIRE(is_switch(R(muscle_model)), "muscle_model = %g must be 0 (simplified (8)) or 1 (Hill (57)/(58))",
            R(muscle_model));
    REQUIRE(is_switch(R(geometry)), "geometry = %g must be 0 (constant moment arms) or 1 (insertion points)",
            R(geometry));
    REQUIRE(is_switch(R(tension_only)), "tension_only = %g must be 0 or 1", R(tension_only));
    REQUIRE(R(g) >= 0.0, "g = %g m/s2 must be >= 0", R(g));
    REQUIRE(R(L1) > 0.0, "L1 = %g m must be > 0", R(L1));
    REQUIRE(R(L2) > 0.0, "L2 = %g m must be > 0", R(L2));
    REQUIRE(R(Lg1) >= 0.0, "Lg1 = %g m must be >= 0", R(Lg1));
    REQUIRE(R(Lg2) >= 0.0, "Lg2 = %g m must be >= 0", R(Lg2));
    REQUIRE(R(M1) > 0.0, "M1 = %g kg must be > 0", R(M1));
    REQUIRE(R(M2) > 0.0, "M2 = %g kg must be > 0", R(M2));
    REQUIRE(R(I1) >= 0.0, "I1 = %g kg.m2 must be >= 0", R(I1));
    REQUIRE(R(I2) >= 0.0, "I2 = %g kg.m2 must be >= 0", R(I2));
    for (c2 = -1.0; c2 <= 1.0; c2 += 2.0) { /* det H is concave in cos q2: extremes suffice */
        arm_inertia(r, c2, &h11, &h12, &h22);
        REQUIRE(h11 * h22 - h12 * h12 > 0.0, "the inertia matrix H is singular (det H = %g at cos q2 = %g); "
                "give I1, I2 or Lg2 a positive value", h11 * h22 - h12 * h12, c2);
    }
    for (i = 0; i < NMUS; i++) {
        REQUIRE(RI(b, i) >= 0.0, "b[%d] = %g s/m (%s) must be >= 0", i + 1, RI(b, i), MUSCLE_NAME[i]);
        REQUIRE(RI(b0, i) >= 0.0, "b0[%d] = %g N.s/m (%s) must be >= 0", i + 1, RI(b0, i), MUSCLE_NAME[i]);
        REQUIRE(RI(abar_max, i) >= 0.0, "abar_max[%d] = %g N (%s) must be >= 0", i + 1, RI(abar_max, i),
                MUSCLE_NAME[i]);
        REQUIRE(RI(fm0, i) > 0.0, "fm0[%d] = %g N (%s) must be > 0", i + 1, RI(fm0, i), MUSCLE_NAME[i]);
        REQUIRE(r[VR_L0[i]] > 0.0, "l0[%d] = %g m (%s) must be > 0", i + 1, r[VR_L0[i]], MUSCLE_NAME[i]);
    }
    muscle_geometry(r, R(q1), R(q2), l, W);
    for (i = 0; i < NMUS; i++) {
        REQUIRE(R(geometry) == 0.0 || l[i] > 1e-6, "muscle %d (%s) has length %g m at the start posture "
                "q = (%g, %g) rad: its insertion points coincide", i + 1, MUSCLE_NAME[i], l[i], R(q1), R(q2));
        s11 += W[0][i] * W[0][i];
        s12 += W[0][i] * W[1][i];
        s22 += W[1][i] * W[1][i];
    }
    /* singular values of W from the eigenvalues of W W^T */
    tr = s11 + s22;
    det = s11 * s22 - s12 * s12;
    smax = sqrt(0.5 * (tr + sqrt(fabs(tr * tr - 4.0 * det))));
    smin = det > 0.0 ? sqrt(det) / smax : 0.0;
    REQUIRE(smax > 0.0 && smin > 1e-6 * smax,
            "the moment-arm matrix W is rank-deficient at the start posture q = (%g, %g) rad (singular values "
            "%g and %g m): the muscles cannot produce every joint torque and W (AB + B0) W^T is not positive "
            "definite; check %s", R(q1), R(q2), smax, smin,
            R(geometry) == 0.0 ? "W1[1..6] and W2[1..6]" : "the insertion points a1..a62 and the start posture");
    return 0;
}
