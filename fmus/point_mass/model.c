/* point_mass: m q'' = tau   (Chopra & Spong (54), Example 1) */

static void model_derivatives(double t, const double *r, const double *x, double *dx) {
    (void)t;
    DX(q) = X(dq);
    DX(dq) = R(tau) / R(m);
}

static void model_outputs(double t, double *r) {
    (void)t;
    R(p) = R(m) * R(dq);
    R(V) = 0.5 * R(m) * R(dq) * R(dq);
}

static int model_check(const double *r, char *msg, size_t len) {
    REQUIRE(R(m) > 0.0, "m = %g kg must be > 0", R(m));
    return 0;
}
