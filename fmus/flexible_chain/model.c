/*
 * flexible_chain: a hand carrying a flexible object modelled as a chain of n
 * masses (Svinin, Goncharenko & Hosoe, "Motion Planning of Human-Like Movements ...",
 * equations (31)-(34), reconstructed (docs/models.md), uniform discretization m = m_o/n, k = n k_o).
 * n is the build parameter BUILD_n (= N_x); see model.toml for the variables.
 *
 *   drive 0:  m_h xh'' = F + k (x_1 - xh)
 *   drive 1:  xh = xh_in (the hand states are frozen)
 *   m x_i'' = k (x_{i-1} - x_i) + k (x_{i+1} - x_i),  x_0 = xh,  no spring beyond x_n
 */

#define NMASS N_x

static int kinematic(const double *r) { return R(drive) != 0.0; }

static void model_derivatives(double t, const double *r, const double *x, double *dx) {
    const double m = R(m_o) / NMASS, k = NMASS * R(k_o);
    const double xh = kinematic(r) ? R(xh_in) : X(hand_x);
    int i;
    (void)t;
    for (i = 0; i < NMASS; i++) {
        const double left = i == 0 ? xh : XI(x, i - 1);
        double f = k * (left - XI(x, i));
        if (i + 1 < NMASS) f += k * (XI(x, i + 1) - XI(x, i));
        DXI(x, i) = XI(v, i);
        DXI(v, i) = f / m;
    }
    if (kinematic(r)) {
        DX(hand_x) = 0.0;
        DX(hand_v) = 0.0;
    } else {
        DX(hand_x) = X(hand_v);
        DX(hand_v) = (R(F) + k * (XI(x, 0) - X(hand_x))) / R(m_h);
    }
}

static void model_outputs(double t, double *r) {
    const double m = R(m_o) / NMASS, k = NMASS * R(k_o);
    const int kin = kinematic(r);
    const double xh = kin ? R(xh_in) : R(hand_x);
    const double vh = kin ? R(vh_in) : R(hand_v);
    double kinetic = 0.0, spring = 0.0, prev = xh;
    int i;
    (void)t;
    for (i = 0; i < NMASS; i++) {
        const double d = RI(x, i) - prev;
        kinetic += RI(v, i) * RI(v, i);
        spring += d * d;
        prev = RI(x, i);
    }
    R(xh) = xh;
    R(vh) = vh;
    R(Fh) = kin ? R(m_h) * R(ah_in) - k * (RI(x, 0) - xh) : R(F);
    R(xo) = RI(x, NMASS - 1);
    R(vo) = RI(v, NMASS - 1);
    R(Eo) = 0.5 * m * kinetic + 0.5 * k * spring;
    R(V) = R(Eo) + 0.5 * R(m_h) * vh * vh;
}

static int model_check(const double *r, char *msg, size_t len) {
    REQUIRE(BUILD_n >= 1 && BUILD_n <= 30 && BUILD_n == NMASS, "n = %d masses is outside [1, 30]", BUILD_n);
    REQUIRE(R(drive) == 0.0 || R(drive) == 1.0, "drive = %g must be 0 (force input F) or 1 (kinematic: xh_in, "
            "vh_in, ah_in)", R(drive));
    REQUIRE(R(m_o) > 0.0, "m_o = %g kg (object mass) must be > 0", R(m_o));
    REQUIRE(R(k_o) > 0.0, "k_o = %g N/m (object stiffness) must be > 0", R(k_o));
    if (kinematic(r))
        REQUIRE(R(m_h) >= 0.0, "m_h = %g kg (hand mass) must be >= 0", R(m_h));
    else
        REQUIRE(R(m_h) > 0.0, "m_h = %g kg (hand mass) must be > 0 when the hand is force-driven (drive = 0)",
                R(m_h));
    return 0;
}
