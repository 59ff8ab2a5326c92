/*
 * arm2: planar two-link arm  M(q) q'' + C(q, q') q' + G(q) + D q' = tau
 * (the Lagrangian agent of Chopra & Spong (47)-(48); standard two-link inertia matrix and
 * Coriolis term; end point as in Tahara & Luo (5)-(7))
 *
 *   M11 = I1 + I2 + m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2)
 *   M12 = I2 + m2 (lc2^2 + l1 lc2 cos q2)
 *   M22 = I2 + m2 lc2^2
 *   C q' = [-h (2 q1' q2' + q2'^2), h q1'^2],  h = m2 l1 lc2 sin q2
 *   G    = dP/dq,  P = g [(m1 lc1 + m2 l1) sin q1 + m2 lc2 sin(q1 + q2)]
 *   D    = diag(d1, d2)
 */

/* inertia matrix entries for cos q2 = c2 */
static void arm2_mass(const double *r, double c2, double *m11, double *m12, double *m22) {
    const double a = R(m2) * R(l1) * R(lc2);
    *m22 = R(I2) + R(m2) * R(lc2) * R(lc2);
    *m12 = *m22 + a * c2;
    *m11 = R(I1) + R(m1) * R(lc1) * R(lc1) + R(m2) * R(l1) * R(l1) + *m22 + 2.0 * a * c2;
}

static void model_derivatives(double t, const double *r, const double *x, double *dx) {
    const double w1 = X(dq1), w2 = X(dq2);
    const double c2 = cos(X(q2)), s2 = sin(X(q2));
    const double c12 = cos(X(q1) + X(q2));
    double m11, m12, m22, b1, b2, det;
    const double h = R(m2) * R(l1) * R(lc2) * s2;
    (void)t;
    arm2_mass(r, c2, &m11, &m12, &m22);
    /* b = tau - C q' - G - D q' */
    b1 = R(tau1) + h * (2.0 * w1 * w2 + w2 * w2) - R(g) * ((R(m1) * R(lc1) + R(m2) * R(l1)) * cos(X(q1)) + R(m2) * R(lc2) * c12) -
         R(d1) * w1;
    b2 = R(tau2) - h * w1 * w1 - R(g) * R(m2) * R(lc2) * c12 - R(d2) * w2;
    det = m11 * m22 - m12 * m12;
    DX(q1) = w1;
    DX(q2) = w2;
    DX(dq1) = (m22 * b1 - m12 * b2) / det;
    DX(dq2) = (m11 * b2 - m12 * b1) / det;
}

static void model_outputs(double t, double *r) {
    const double w1 = R(dq1), w2 = R(dq2);
    const double s1 = sin(R(q1)), s12 = sin(R(q1) + R(q2));
    double m11, m12, m22;
    (void)t;
    arm2_mass(r, cos(R(q2)), &m11, &m12, &m22);
    R(x) = R(l1) * cos(R(q1)) + R(l2) * cos(R(q1) + R(q2));
    R(y) = R(l1) * s1 + R(l2) * s12;
    /* P - P_min with P_min = -g (m1 lc1 + m2 l1 + m2 lc2), reached hanging straight down */
    R(V) = 0.5 * (m11 * w1 * w1 + 2.0 * m12 * w1 * w2 + m22 * w2 * w2) +
           R(g) * ((R(m1) * R(lc1) + R(m2) * R(l1)) * (1.0 + s1) + R(m2) * R(lc2) * (1.0 + s12));
}

static int model_check(const double *r, char *msg, size_t len) {
    double m11, m12, m22, c2;
    REQUIRE(R(m1) > 0.0, "m1 = %g kg must be > 0", R(m1));
    REQUIRE(R(m2) > 0.0, "m2 = %g kg must be > 0", R(m2));
    REQUIRE(R(l1) > 0.0, "l1 = %g m must be > 0", R(l1));
    REQUIRE(R(l2) > 0.0, "l2 = %g m must be > 0", R(l2));
    REQUIRE(R(lc1) >= 0.0, "lc1 = %g m must be >= 0", R(lc1));
    REQUIRE(R(lc2) >= 0.0, "lc2 = %g m must be >= 0", R(lc2));
    REQUIRE(R(I1) >= 0.0, "I1 = %g kg.m2 must be >= 0", R(I1));
    REQUIRE(R(I2) >= 0.0, "I2 = %g kg.m2 must be >= 0", R(I2));
    REQUIRE(R(g) >= 0.0, "g = %g m/s2 must be >= 0", R(g));
    REQUIRE(R(d1) >= 0.0, "d1 = %g N.m.s/rad must be >= 0", R(d1));
    REQUIRE(R(d2) >= 0.0, "d2 = %g N.m.s/rad must be >= 0", R(d2));
    /* det M(q) is concave in cos q2, so its minimum is at cos q2 = +1 or -1 */
    for (c2 = -1.0; c2 <= 1.0; c2 += 2.0) {
        arm2_mass(r, c2, &m11, &m12, &m22);
        REQUIRE(m11 * m22 - m12 * m12 > 0.0, "the inertia matrix is singular (det M = %g at cos q2 = %g); "
                "give I1, I2 or lc2 a positive value", m11 * m22 - m12 * m12, c2);
    }
    return 0;
}
