/* pendulum: q'' + d q' + (g/L) sin q = u   (Chopra & Spong (57), Example 2) */

static void model_derivatives(double t, const double *r, const double *x, double *dx) {
    (void)t;
    DX(q) = X(dq);
    DX(dq) = R(u) - R(d) * X(dq) - R(g) / R(L) * sin(X(q));
}

static void model_outputs(double t, double *r) {
    (void)t;
    R(V) = 0.5 * R(dq) * R(dq) + R(g) / R(L) * (1.0 - cos(R(q)));
}

static int model_check(const double *r, char *msg, size_t len) {
    REQUIRE(R(L) > 0.0, "L = %g m must be > 0", R(L));
    REQUIRE(R(g) >= 0.0, "g = %g m/s2 must be >= 0", R(g));
    REQUIRE(R(d) >= 0.0, "d = %g 1/s must be >= 0", R(d));
    return 0;
}
