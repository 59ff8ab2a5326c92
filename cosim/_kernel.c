/* The compiled stepping loop of the master (cosim.kernel).
 *
 * It runs stretches of ticks of plants, constant-delay links and the shipped coupling
 * laws, calling back into Python for the controllers and links it does not carry itself
 * (py_step, py_net): Jacobi stepping of FMI 2 / FMI 3 Co-Simulation FMUs through
 * their raw function pointers, ring-buffer delays, hold-last-value inputs, the laws of
 * cosim/controllers (kuramoto, output_sync, nonlinear_sync with a static χ,
 * spring_damper) and the recorder's rows. Links with loss or a random or time-varying
 * delay are "scheduled" (LINK_SCHED): their schedule does not depend on the values, so
 * cosim/kernel_links.py draws it per chunk in Python and C moves the values by it. It
 * does exactly what cosim/master.py does for such a stretch, in the same order and with
 * the same floating-point operations (built with -ffp-contract=off, neighbour sums in
 * slot order from 0.0), so the two give identical bytes; Python keeps everything else.
 */
#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

typedef int (*fmi2DoStepF)(void *, double, double, int);
typedef int (*fmi2GetRealF)(void *, const unsigned *, size_t, double *);
typedef int (*fmi2SetRealF)(void *, const unsigned *, size_t, const double *);
typedef int (*fmi3DoStepF)(void *, double, double, bool, bool *, bool *, bool *, double *);
typedef int (*fmi3GetF)(void *, const unsigned *, size_t, double *, size_t);
typedef int (*fmi3SetF)(void *, const unsigned *, size_t, const double *, size_t);

typedef struct {
    int kind;              /* 2 or 3 */
    void *component;
    void *do_step, *get, *set;
    int n_out;
    const unsigned *out_vr;
    double *out;           /* current outputs, n_out */
    long long period;      /* ticks */
} KPlant;

enum { END_PLANT = 0, END_CONTROLLER = 1 };

/* LINK_SCHED: per chunk, whether each message is dropped and which arrivals happen at which
 * step (cosim/kernel_links.py); the values in flight are kept by message number. Apart
 * from KLink, so that the links every tick walks stay small in the cache. */
typedef struct KSched {
    double *store;         /* cap * n: message i at i % cap */
    long long cap;
    long long msg;         /* messages sent on the link so far (the next one's number) */
    const signed char *drop;   /* per message of the chunk, from message number drop0 */
    long long drop0;
    const long long *ev;   /* n_ev arrivals, in order: key 2·step + phase (0: the delivery
                            * before the controllers, 1: right after this link sends),
                            * the message held after it, messages, Σ delay, max delay */
    long long n_ev, ev_at;
    long long dropped, delay_sum, delay_max;   /* of this stretch, in ticks */
} KSched;

typedef struct {
    int src_kind, src;     /* sender: a plant or a controller (index) */
    int dst_kind, dst;     /* receiver */
    int n;                 /* values per message */
    const int *src_pos;    /* positions in the sender's outputs */
    const unsigned *dst_vr;/* receiving plant's input value references */
    long long delay;       /* ticks, a multiple of the step */
    double *ring;          /* slots * n: the messages in flight, by send step */
    int *full;             /* slots: whether a message was sent at that step */
    long long slots;       /* delay / step (0: no delay) */
    double *held;          /* n: what the receiver holds (hold-last) */
    int has_held;          /* 0 before the first arrival under initial history "none" */
    int mode;              /* LINK_RING, LINK_SCHED (sched_send) or LINK_NET (py_net) */
    /* a switching schedule (any mode): active at step s is act[s - act0]; NULL: always.
     * Beside has_held: every law reads both for every neighbour slot (one cache line) */
    const signed char *act;
    long long act0;
    long long sent, delivered;   /* messages in this stretch (the network's statistics) */
    struct KSched *sched;  /* LINK_SCHED: its schedule (cold: only those links read it) */
} KLink;

/* LINK_NET: a link on a shared medium or a node, or with a send trigger (and, in a run with
 * any of these, every link that is not a ring). Python's network carries its messages from
 * inside the loop: py_net
 * is called twice per tick, where master.py sends and delivers, and writes what the
 * receiver holds into held / has_held (and a plant's inputs itself). */
enum { LINK_RING = 0, LINK_SCHED = 1, LINK_NET = 2 };

enum { LAW_KURAMOTO = 1, LAW_OUTPUT_SYNC = 2, LAW_NONLINEAR = 3, LAW_SPRING_DAMPER = 4,
       LAW_SPRING_CHI = 5,       /* nonlinear_sync with the dynamic spring-damper χ */
       LAW_TRACKING = 6,         /* delayed_tracking of point masses */
       LAW_PYTHON = 99 };        /* a plug-in stepped in Python, through KModel.py_step */
enum { CHI_LINEAR = 0, CHI_TANH = 1, CHI_SIN = 2, CHI_SATURATION = 3, CHI_CUBIC = 4 };

typedef struct {
    int law;
    long long period;      /* ticks, a multiple of the step */
    int d;                 /* size of the own output y */
    int y_link;            /* the link into port y */
    int n_nbr;             /* slots of port nbr, in slot order */
    const int *nbr_link;
    const double *nbr_w;
    int n_out;             /* values of all output ports, concatenated */
    double *out;
    int n_ports;           /* output ports and where each starts in out */
    const int *port_at;
    double K, sigma, a, limit, B;
    int N;                 /* kuramoto: N of (39), 0: neighbours present + 1 */
    int chi;
    int n_gain;            /* output_sync: K(t) held from t_i ("previous"); 0: constant K */
    const double *gain_t, *gain_v;
    double h;              /* spring-damper χ: step; K stiffness, B the midpoint damping */
    double *z;             /* n_nbr spring states, by slot */
    int *seen;             /* n_nbr: the edge has delivered once */
    int *order;            /* slots in the order first seen (the order Vc sums them) */
    int n_seen;
    double lam, mass;      /* delayed_tracking: λ of r = q̇ + λ q, the point mass m */
    int exact;             /* 1: the zero-order-hold feedback, 0: the continuous-time one */
    int gain_linear;       /* output_sync: K(t) interpolated linearly (as np.interp) */
} KCtrl;

enum { K_OK = 0, K_FMU_ERROR = 1, K_NAN = 2, K_TERMINATE = 3, K_CTRL_NAN = 4, K_GET_ERROR = 5,
       K_SET_ERROR = 6, K_PYTHON = 7 };   /* K_FMU_ERROR: the doStep call; K_PYTHON: py_step failed */

/* Steps every LAW_PYTHON controller due at the tick (their outputs into KCtrl.out);
 * nonzero: it failed, and Python holds the error. */
typedef int (*py_step_f)(long long tick);
/* phase 0: after the plants were sampled (their messages, then the first delivery);
 * phase 1: after the controllers (their messages, the second delivery, plant inputs).
 * Each runs before the ring links' work of its phase, so that a failure in it finds them
 * as the Python master would have left them but for the messages it sent before (which
 * kernel.py counts). */
typedef int (*py_net_f)(long long tick, int phase);

typedef struct {
    int code;
    int plant;             /* or controller (K_CTRL_NAN) */
    int index;             /* output position (NaN) or output port (K_CTRL_NAN) */
    long long tick;
    int status;
} KResult;

enum { REC_PLANT = 0, REC_CONTROLLER = 1 };

typedef struct {
    KPlant *P; int np;
    KLink *L; int nl;
    KCtrl *C; int nc;
    long long step;
    double t0, tick_s;
    long long record_every;
    int ncol;              /* recorded columns after time */
    const int *col_kind, *col_src, *col_pos;
    double *rec;           /* rec_cap rows of 1 + ncol */
    long long rec_cap;
    void *py_step;         /* py_step_f, or NULL without LAW_PYTHON controllers */
    void *py_net;          /* py_net_f, or NULL without LINK_NET links (and media, nodes) */
} KModel;

/* sizeof and offsetof of every structure shared with ctypes, for kernel.py to compare */
#define F(S, f) offsetof(S, f)
long long cosim_kernel_layout(long long *out, int cap) {
    long long v[] = {
        sizeof(KPlant), F(KPlant, kind), F(KPlant, component), F(KPlant, do_step), F(KPlant, get),
        F(KPlant, set), F(KPlant, n_out), F(KPlant, out_vr), F(KPlant, out), F(KPlant, period),
        sizeof(KLink), F(KLink, src_kind), F(KLink, src), F(KLink, dst_kind), F(KLink, dst),
        F(KLink, n), F(KLink, src_pos), F(KLink, dst_vr), F(KLink, delay), F(KLink, ring),
        F(KLink, full), F(KLink, slots), F(KLink, held), F(KLink, has_held), F(KLink, mode),
        F(KLink, act), F(KLink, act0), F(KLink, sent), F(KLink, delivered), F(KLink, sched),
        sizeof(KSched), F(KSched, store), F(KSched, cap), F(KSched, msg), F(KSched, drop),
        F(KSched, drop0), F(KSched, ev), F(KSched, n_ev), F(KSched, ev_at), F(KSched, dropped),
        F(KSched, delay_sum), F(KSched, delay_max),
        sizeof(KCtrl), F(KCtrl, law), F(KCtrl, period), F(KCtrl, d), F(KCtrl, y_link),
        F(KCtrl, n_nbr), F(KCtrl, nbr_link), F(KCtrl, nbr_w), F(KCtrl, n_out), F(KCtrl, out),
        F(KCtrl, n_ports), F(KCtrl, port_at), F(KCtrl, K), F(KCtrl, sigma), F(KCtrl, a),
        F(KCtrl, limit), F(KCtrl, B), F(KCtrl, N), F(KCtrl, chi), F(KCtrl, n_gain),
        F(KCtrl, gain_t), F(KCtrl, gain_v), F(KCtrl, h), F(KCtrl, z), F(KCtrl, seen),
        F(KCtrl, order), F(KCtrl, n_seen), F(KCtrl, lam), F(KCtrl, mass), F(KCtrl, exact),
        F(KCtrl, gain_linear),
        sizeof(KResult), F(KResult, code), F(KResult, plant), F(KResult, index), F(KResult, tick),
        F(KResult, status),
        sizeof(KModel), F(KModel, P), F(KModel, np), F(KModel, L), F(KModel, nl), F(KModel, C),
        F(KModel, nc), F(KModel, step), F(KModel, t0), F(KModel, tick_s), F(KModel, record_every),
        F(KModel, ncol), F(KModel, col_kind), F(KModel, col_src), F(KModel, col_pos),
        F(KModel, rec), F(KModel, rec_cap), F(KModel, py_step), F(KModel, py_net),
    };
    int n = (int)(sizeof v / sizeof v[0]);
    for (int i = 0; i < n && i < cap; i++) out[i] = v[i];
    return n;
}

/* noSetFMUStatePriorToCurrentPoint is false: the master may roll the FMU back later
 * (checkpoints, algebraic loops), which the FMI standard forbids after a true */
static int plant_step(KPlant *p, double t, double h) {
    if (p->kind == 2) return ((fmi2DoStepF)p->do_step)(p->component, t, h, 0);
    bool ev = false, term = false, early = false;
    double last = 0.0;
    int s = ((fmi3DoStepF)p->do_step)(p->component, t, h, false, &ev, &term, &early, &last);
    if (s <= 1 && term) return 100;
    return s;
}

static int plant_read(KPlant *p) {
    if (p->kind == 2) return ((fmi2GetRealF)p->get)(p->component, p->out_vr, (size_t)p->n_out, p->out);
    return ((fmi3GetF)p->get)(p->component, p->out_vr, (size_t)p->n_out, p->out, (size_t)p->n_out);
}

static int plant_write(KPlant *p, const unsigned *vr, int n, const double *v) {
    if (p->kind == 2) return ((fmi2SetRealF)p->set)(p->component, vr, (size_t)n, v);
    return ((fmi3SetF)p->set)(p->component, vr, (size_t)n, v, (size_t)n);
}

/* The receiver takes a message: it holds it, and a plant's inputs are set to it. */
static int arrive(KModel *m, KLink *q, const double *msg) {
    memcpy(q->held, msg, sizeof(double) * (size_t)q->n);
    q->has_held = 1;
    q->delivered++;
    if (q->dst_kind == END_PLANT) return plant_write(&m->P[q->dst], q->dst_vr, q->n, q->held);
    return 0;
}

/* A scheduled link's arrival with this key, if it is the next one: the receiver holds the
 * last message the network would pop (FIFO, or (due, seq) order) and counts them all. */
static int sched_deliver(KModel *m, KLink *q, long long key) {
    KSched *k = q->sched;
    if (k->ev_at >= k->n_ev || k->ev[5 * k->ev_at] != key) return 0;
    const long long *e = k->ev + 5 * k->ev_at++;
    q->delivered += e[2] - 1;             /* arrive counts the one held */
    k->delay_sum += e[3];
    if (e[4] > k->delay_max) k->delay_max = e[4];
    return arrive(m, q, k->store + (size_t)((e[1] % k->cap) * q->n));
}

/* A scheduled link sends message number msg at step s: dropped, or kept until it arrives;
 * then what arrives right after a send at s (a plant's link: all of its arrivals at s). */
static int sched_send(KModel *m, KLink *q, long long s, const double *src) {
    KSched *k = q->sched;
    long long i = k->msg++;
    q->sent++;
    if (k->drop[i - k->drop0]) k->dropped++;
    else {
        double *dst = k->store + (size_t)((i % k->cap) * q->n);
        for (int j = 0; j < q->n; j++) dst[j] = src[q->src_pos[j]];
    }
    return sched_deliver(m, q, 2 * s + 1);
}

/* Whether a controller takes a neighbour slot at step s: delivered and active. */
static int slot_on(const KLink *q, long long s) {
    return q->has_held && (q->act == NULL || q->act[s - q->act0]);
}

/* At send step s, the message sent D steps ago on a delayed link arrives. */
static int link_deliver(KModel *m, KLink *q, long long s) {
    if (q->mode == LINK_SCHED) return sched_deliver(m, q, 2 * s);
    if (q->slots == 0) return 0;
    long long i = s % q->slots;
    if (!q->full[i]) return 0;
    q->full[i] = 0;
    return arrive(m, q, q->ring + (size_t)(i * q->n));
}

/* The sender's current value leaves at send step s: at once without delay, else into the
 * slot s % D that link_deliver emptied at this step. */
static int link_send(KModel *m, KLink *q, long long s, const double *src) {
    if (q->mode == LINK_SCHED) return sched_send(m, q, s, src);
    double msg[64];
    double *dst = q->slots == 0 ? msg : q->ring + (size_t)((s % q->slots) * q->n);
    for (int j = 0; j < q->n; j++) dst[j] = src[q->src_pos[j]];
    q->sent++;
    if (q->slots == 0) return arrive(m, q, msg);
    q->full[s % q->slots] = 1;
    return 0;
}

static double chi(const KCtrl *c, double z) {
    switch (c->chi) {
    case CHI_TANH: return c->K * tanh(c->a * z);
    case CHI_SIN: return c->K * sin(c->a * z);
    case CHI_SATURATION: return c->K * (z < -c->limit ? -c->limit : z > c->limit ? c->limit : z);
    case CHI_CUBIC: return c->K * pow(z, 3.0);
    default: return c->K * z;
    }
}

/* output_sync's K(t): table values held from their time on ("previous", the first before
 * it), or interpolated as np.interp does: the end values beyond the ends, a value at a
 * knot, else slope·(t − t_j) + v_j with slope = (v_{j+1} − v_j)/(t_{j+1} − t_j) */
static double gain_at(const KCtrl *c, double t) {
    int n = c->n_gain;
    if (n == 0) return c->K;
    int k = 0;                             /* knots at or before t */
    while (k < n && c->gain_t[k] <= t) k++;
    if (!c->gain_linear) return c->gain_v[k > 0 ? k - 1 : 0];
    if (k == 0) return c->gain_v[0];
    if (k == n) return c->gain_v[n - 1];
    int j = k - 1;
    const double *x = c->gain_t, *v = c->gain_v;
    if (x[j] == t) return v[j];
    double slope = (v[j + 1] - v[j]) / (x[j + 1] - x[j]);
    double r = slope * (t - x[j]) + v[j];
    if (isnan(r)) {
        r = slope * (t - x[j + 1]) + v[j + 1];
        if (isnan(r) && v[j] == v[j + 1]) r = v[j];
    }
    return r;
}

/* nonlinear_sync's spring-damper χ, scalar outputs: u = Σ w (K z + B' e), then the
 * storage Vc = Σ w ½ K z² of every edge seen, then z += h e */
static void spring_chi_step(KCtrl *c, const KLink *L, long long s) {
    double y = L[c->y_link].held[0], u = 0.0, vc = 0.0;
    for (int k = 0; k < c->n_nbr; k++) {
        const KLink *q = &L[c->nbr_link[k]];
        if (!slot_on(q, s)) continue;
        if (!c->seen[k]) { c->seen[k] = 1; c->order[c->n_seen++] = k; }
        u += c->nbr_w[k] * (c->K * c->z[k] + c->B * (q->held[0] - y));
    }
    for (int i = 0; i < c->n_seen; i++) {
        int k = c->order[i];
        vc += c->nbr_w[k] * 0.5 * c->K * (c->z[k] * c->z[k]);
    }
    for (int k = 0; k < c->n_nbr; k++) {
        const KLink *q = &L[c->nbr_link[k]];
        if (slot_on(q, s)) c->z[k] += c->h * (q->held[0] - y);
    }
    c->out[0] = u;
    c->out[1] = vc;
}

/* delayed_tracking of a point mass, y = [q, q̇]: τ̄ = K Σ w (r_j − r), r = q̇ + λ q, and the
 * preliminary feedback; outputs u = τ, r, ubar = τ̄, Vr = ½ m r² */
static void tracking_step(KCtrl *c, const KLink *L, long long s) {
    const double *y = L[c->y_link].held;
    double lam = c->lam, r = y[1] + lam * y[0], acc = 0.0;
    int present = 0;
    for (int k = 0; k < c->n_nbr; k++) {
        const KLink *q = &L[c->nbr_link[k]];
        if (!slot_on(q, s)) continue;
        present++;
        acc += c->nbr_w[k] * ((q->held[1] + lam * q->held[0]) - r);
    }
    double tbar = present ? c->K * acc : 0.0;
    double tau = c->exact ? (tbar - lam * c->mass * y[1]) / (1.0 + 0.5 * lam * c->h)
                          : tbar - lam * c->mass * y[1];
    c->out[0] = tau;
    c->out[1] = r;
    c->out[2] = tbar;
    c->out[3] = 0.5 * c->mass * (r * r);
}

/* A law at step s (time t): neighbour slots that are not on are skipped, as
 * ControllerRuntime.assemble leaves them out of Neighbours. */
static void law_step(KCtrl *c, const KLink *L, double t, long long s) {
    const double *y = L[c->y_link].held;
    if (c->law == LAW_SPRING_CHI) { spring_chi_step(c, L, s); return; }
    if (c->law == LAW_TRACKING) { tracking_step(c, L, s); return; }
    int d = c->d, present = 0;
    for (int k = 0; k < c->n_nbr; k++) present += slot_on(&L[c->nbr_link[k]], s);
    double *u = c->out;                       /* port u comes first */
    if (c->law == LAW_SPRING_DAMPER) {        /* y = [x, v]: u has d/2 values */
        int h = d / 2;
        for (int e = 0; e < h; e++) {
            double acc = 0.0;
            for (int k = 0; k < c->n_nbr; k++) {
                const KLink *q = &L[c->nbr_link[k]];
                if (!slot_on(q, s)) continue;
                const double *yj = q->held;
                acc += c->nbr_w[k] * (c->K * (yj[e] - y[e]) + c->B * (yj[h + e] - y[h + e]));
            }
            u[e] = present ? acc : 0.0;
        }
        return;
    }
    double g = 1.0;
    if (c->law == LAW_KURAMOTO) g = c->K / (double)(c->N > 0 ? c->N : present + 1);
    else if (c->law == LAW_OUTPUT_SYNC) g = gain_at(c, t);
    for (int e = 0; e < d; e++) {
        double acc = 0.0;
        for (int k = 0; k < c->n_nbr; k++) {
            const KLink *q = &L[c->nbr_link[k]];
            if (!slot_on(q, s)) continue;
            double yj = q->held[e], w = c->nbr_w[k];
            if (c->law == LAW_KURAMOTO) acc += w * sin(yj - y[e]);
            else if (c->law == LAW_OUTPUT_SYNC) acc += w * (c->sigma * yj - y[e]);
            else acc += w * chi(c, yj - y[e]);
        }
        if (c->law == LAW_NONLINEAR) u[e] = acc;      /* u = 0 + Σ w χ: no gain */
        else u[e] = present ? g * acc : 0.0;
    }
    if (c->law == LAW_NONLINEAR) u[d] = 0.0;          /* Vc of a static χ */
}

static int ctrl_check(const KCtrl *c, KResult *res) {
    for (int p = 0; p < c->n_ports; p++) {
        int end = p + 1 < c->n_ports ? c->port_at[p + 1] : c->n_out;
        for (int j = c->port_at[p]; j < end; j++)
            if (!isfinite(c->out[j])) { res->index = p; return 1; }
    }
    return 0;
}

#define FAIL(c, who, st) do { res->code = (c); res->plant = (who); res->tick = k; \
                              res->status = (st); return rows; } while (0)

/* Run ticks (tick0, tick0 + nsteps*step]; plants were last stepped to tick0.
 * Returns rows written to rec (at most rec_cap). */
long long cosim_kernel_run(KModel *m, long long tick0, long long nsteps, KResult *res) {
    long long rows = 0, k = tick0, step = m->step;
    KPlant *P = m->P;
    KLink *L = m->L;
    res->code = K_OK;
    for (long long s = 0; s < nsteps; s++) {
        double t = m->t0 + (double)k * m->tick_s;
        for (int i = 0; i < m->np; i++) {
            KPlant *p = &P[i];
            if (k % p->period) continue;
            int st = plant_step(p, t, (double)p->period * m->tick_s);
            if (st > 1) FAIL(st == 100 ? K_TERMINATE : K_FMU_ERROR, i, st);
        }
        k += step;
        t = m->t0 + (double)k * m->tick_s;
        long long sstep = k / step;
        /* sample the plants; NaN/Inf stops the run */
        for (int i = 0; i < m->np; i++) {
            KPlant *p = &P[i];
            int st = plant_read(p);
            if (st > 1) FAIL(K_GET_ERROR, i, st);
            for (int j = 0; j < p->n_out; j++)
                if (!isfinite(p->out[j])) { res->index = j; FAIL(K_NAN, i, 0); }
        }
        /* the network delivers what is due at k, plant outputs are sent */
        if (m->py_net) {     /* first: a failure there leaves these ring links untouched */
            int st = ((py_net_f)m->py_net)(k, 0);
            if (st) FAIL(K_PYTHON, 0, st);
        }
        for (int l = 0; l < m->nl; l++) {
            KLink *q = &L[l];
            if (q->mode == LINK_NET) continue;
            int st = link_deliver(m, q, sstep);
            if (st <= 1 && q->src_kind == END_PLANT) st = link_send(m, q, sstep, P[q->src].out);
            if (st > 1) FAIL(K_SET_ERROR, q->dst, st);
        }
        /* controllers due at k (they read only what was delivered before: any order), then
         * their outputs are sent */
        int py_due = 0;
        for (int c = 0; c < m->nc; c++) {
            KCtrl *q = &m->C[c];
            if (k % q->period) continue;
            if (q->law == LAW_PYTHON) { py_due = 1; continue; }
            law_step(q, L, t, sstep);
            if (ctrl_check(q, res)) FAIL(K_CTRL_NAN, c, 0);
        }
        if (py_due) {
            int st = ((py_step_f)m->py_step)(k);
            if (st) FAIL(K_PYTHON, 0, st);
        }
        if (m->py_net) {
            int st = ((py_net_f)m->py_net)(k, 1);
            if (st) FAIL(K_PYTHON, 0, st);
        }
        for (int l = 0; l < m->nl; l++) {
            KLink *q = &L[l];
            if (q->mode == LINK_NET || q->src_kind != END_CONTROLLER || k % m->C[q->src].period) continue;
            int st = link_send(m, q, sstep, m->C[q->src].out);
            if (st > 1) FAIL(K_SET_ERROR, q->dst, st);
        }
        if (k % m->record_every == 0 && rows < m->rec_cap) {
            double *row = m->rec + (size_t)(rows * (m->ncol + 1));
            row[0] = t;
            for (int c = 0; c < m->ncol; c++)
                row[c + 1] = m->col_kind[c] == REC_PLANT ? P[m->col_src[c]].out[m->col_pos[c]]
                                                         : m->C[m->col_src[c]].out[m->col_pos[c]];
            rows++;
        }
    }
    res->tick = k;
    return rows;
}
