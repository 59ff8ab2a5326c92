/* phase_oscillator: theta' = omega + u   (Chopra & Spong (39)-(41)) */

static void model_derivatives(double t, const double *r, const double *x, double *dx) {
    (void)t;
    (void)x;
    DX(theta) = R(omega) + R(u);
}

static void model_outputs(double t, double *r) {
    (void)t;
    R(dtheta) = R(omega) + R(u);
}

static int model_check(const double *r, char *msg, size_t len) {
    (void)r;
    (void)msg;
    (void)len;
    return 0; /* every finite omega is valid; finiteness is checked by the glue */
}
