/* Gaussian belief propagation on one robot's part of the graph; see gbp_core.h. Every
 * operation mirrors swarm_fg/decentral/gbp.py, factors.py and gaussian.py line for line in
 * meaning (same ridges, trust region, angle wrapping, Huber kernel, summation order). */
#include "gbp_core.h"

#include <math.h>
#include <string.h>

#ifdef GBP_SINGLE
#define R_COS cosf
#define R_SIN sinf
#define R_ATAN2 atan2f
#define R_SQRT sqrtf
#define R_FMOD fmodf
#define R_HYPOT hypotf
#define R_FABS fabsf
#else
#define R_COS cos
#define R_SIN sin
#define R_ATAN2 atan2
#define R_SQRT sqrt
#define R_FMOD fmod
#define R_HYPOT hypot
#define R_FABS fabs
#endif

#define PI ((gbp_real)3.14159265358979323846)
#define TWO_PI ((gbp_real)6.28318530717958647692)
#ifdef GBP_SINGLE
/* float resolves ~1e-7: below 1e-6 of the largest eigenvalue an axis is rounding noise (with
 * Python's 1e-9 the float build strayed by up to 115 sigmas on a flock seed; see README.md) */
#define PINV_RCOND ((gbp_real)1e-6)
#else
#define PINV_RCOND ((gbp_real)1e-9) /* gaussian._RIDGE: relative eigenvalue counted as empty */
#endif
#define SCHUR_RIDGE ((gbp_real)1e-9)  /* relative ridge of the marginalised block (gbp.update_factors) */
#define VAR_RIDGE ((gbp_real)1e-6)    /* gbp._RIDGE: information added to every belief */
#define MIN_RANGE_M ((gbp_real)0.05)  /* factors.MIN_RANGE_M */

/* ---- small linear algebra (3x3 row-major) ------------------------------------------------ */

/* Python's float %: the result has the divisor's sign. */
static gbp_real pymod(gbp_real a, gbp_real b) {
    gbp_real r = R_FMOD(a, b);
    if (r != 0 && ((r < 0) != (b < 0))) r += b;
    return r;
}

/* (a + pi) % 2pi - pi: [-pi, pi), the wrapping of gbp.py and gaussian.py */
static gbp_real wrap_pm(gbp_real a) { return pymod(a + PI, TWO_PI) - PI; }

/* core.convert.wrap_angle: (-pi, pi] */
static gbp_real wrap_angle(gbp_real a) {
    gbp_real w = pymod(a + PI, TWO_PI) - PI;
    return w <= -PI ? w + TWO_PI : w;
}

/* Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations: a = v diag(w) v^T,
 * eigenvectors in v's columns. */
static void eig3(const gbp_real a_in[9], gbp_real w[3], gbp_real v[9]) {
    gbp_real a[9];
    int sweep, p, q, r;
    memcpy(a, a_in, sizeof a);
    for (p = 0; p < 9; p++) v[p] = (p % 4 == 0) ? 1 : 0;
    for (sweep = 0; sweep < 50; sweep++) {
        gbp_real off = R_FABS(a[1]) + R_FABS(a[2]) + R_FABS(a[5]);
        if (off == 0) break;
        for (p = 0; p < 2; p++) {
            for (q = p + 1; q < 3; q++) {
                gbp_real apq = a[3 * p + q], app = a[4 * p], aqq = a[4 * q], g, theta, t, c, s;
                if (apq == 0) continue;
                g = 100 * R_FABS(apq);
                if (sweep > 3 && R_FABS(app) + g == R_FABS(app) && R_FABS(aqq) + g == R_FABS(aqq)) {
                    a[3 * p + q] = a[3 * q + p] = 0;
                    continue;
                }
                theta = (aqq - app) / (2 * apq);
                if (R_FABS(theta) > (gbp_real)1e15) { /* theta^2 would overflow the sum's precision */
                    t = 1 / (2 * theta);
                } else {
                    t = 1 / (R_FABS(theta) + R_SQRT(theta * theta + 1));
                    if (theta < 0) t = -t;
                }
                c = 1 / R_SQRT(t * t + 1);
                s = t * c;
                a[4 * p] = app - t * apq;
                a[4 * q] = aqq + t * apq;
                a[3 * p + q] = a[3 * q + p] = 0;
                for (r = 0; r < 3; r++) {
                    gbp_real arp, arq, vrp, vrq;
                    if (r != p && r != q) {
                        arp = a[3 * r + p];
                        arq = a[3 * r + q];
                        a[3 * r + p] = a[3 * p + r] = c * arp - s * arq;
                        a[3 * r + q] = a[3 * q + r] = s * arp + c * arq;
                    }
                    vrp = v[3 * r + p];
                    vrq = v[3 * r + q];
                    v[3 * r + p] = c * vrp - s * vrq;
                    v[3 * r + q] = s * vrp + c * vrq;
                }
            }
        }
    }
    w[0] = a[0];
    w[1] = a[4];
    w[2] = a[8];
}

/* Solve a x = b for 3x3 a and 4 right-hand sides (b 3x4 row-major, overwritten by x), Gaussian
 * elimination with partial pivoting (as LAPACK gesv). */
static void solve3x4(gbp_real a[9], gbp_real b[12]) {
    int k, i, j;
    for (k = 0; k < 3; k++) {
        int piv = k;
        for (i = k + 1; i < 3; i++)
            if (R_FABS(a[3 * i + k]) > R_FABS(a[3 * piv + k])) piv = i;
        if (piv != k) {
            for (j = 0; j < 3; j++) {
                gbp_real t = a[3 * k + j];
                a[3 * k + j] = a[3 * piv + j];
                a[3 * piv + j] = t;
            }
            for (j = 0; j < 4; j++) {
                gbp_real t = b[4 * k + j];
                b[4 * k + j] = b[4 * piv + j];
                b[4 * piv + j] = t;
            }
        }
        for (i = k + 1; i < 3; i++) {
            gbp_real f = a[3 * i + k] / a[4 * k];
            for (j = k; j < 3; j++) a[3 * i + j] -= f * a[3 * k + j];
            for (j = 0; j < 4; j++) b[4 * i + j] -= f * b[4 * k + j];
        }
    }
    for (k = 2; k >= 0; k--) {
        for (j = 0; j < 4; j++) {
            gbp_real s = b[4 * k + j];
            for (i = k + 1; i < 3; i++) s -= a[3 * k + i] * b[4 * i + j];
            b[4 * k + j] = s / a[4 * k];
        }
    }
}

/* ---- Gaussian messages (gaussian.py) --------------------------------------------------- */

/* m.lam @ (m.mean - ref); the mean's heading is unwrapped next to at: its offset from at as it
 * is, plus at - ref wrapped to [-pi, pi) */
static void eta_about(const gbp_gauss *m, gbp_real at, const gbp_real ref[3], gbp_real out[3]) {
    gbp_real dx[3];
    int i;
    dx[0] = m->mean[0] - ref[0];
    dx[1] = m->mean[1] - ref[1];
    dx[2] = (m->mean[2] - at) + wrap_pm(at - ref[2]);
    for (i = 0; i < 3; i++) out[i] = m->lam[3 * i] * dx[0] + m->lam[3 * i + 1] * dx[1] + m->lam[3 * i + 2] * dx[2];
}

/* inv = lam^-1 (lam symmetric) if lam is positive definite with its smallest eigenvalue surely
 * above 1e-6 of its largest: lambda_min >= 1 / trace(lam^-1) > 1e-6 trace(lam) >= 1e-6 lambda_max.
 * Then the pseudo-inverse below keeps every axis and clips none: it is this inverse. 0 otherwise. */
static int well_conditioned_inverse(const gbp_real a[9], gbp_real inv[9]) {
    gbp_real l00, l10, l20, l11, l21, l22, i00, i10, i20, i11, i21, i22, tr;
    if (!(a[0] > 0)) return 0;
    l00 = R_SQRT(a[0]);
    l10 = a[3] / l00;
    l20 = a[6] / l00;
    l11 = a[4] - l10 * l10;
    if (!(l11 > 0)) return 0;
    l11 = R_SQRT(l11);
    l21 = (a[7] - l20 * l10) / l11;
    l22 = a[8] - l20 * l20 - l21 * l21;
    if (!(l22 > 0)) return 0;
    l22 = R_SQRT(l22);
    /* L^-1 (lower triangular), then lam^-1 = L^-T L^-1 */
    i00 = 1 / l00;
    i11 = 1 / l11;
    i22 = 1 / l22;
    i10 = -l10 * i00 / l11;
    i21 = -l21 * i11 / l22;
    i20 = -(l20 * i00 + l21 * i10) / l22;
    inv[0] = i00 * i00 + i10 * i10 + i20 * i20;
    inv[1] = inv[3] = i10 * i11 + i20 * i21;
    inv[2] = inv[6] = i20 * i22;
    inv[4] = i11 * i11 + i21 * i21;
    inv[5] = inv[7] = i21 * i22;
    inv[8] = i22 * i22;
    tr = inv[0] + inv[4] + inv[8];
    return tr > 0 && 1 / tr > (gbp_real)1e-6 * (a[0] + a[4] + a[8]);
}

/* The message with information lam and vector eta in coordinates x - ref: lam symmetrised and
 * clipped to positive semi-definite, mean = ref + pinv(lam) eta (eigenvalues at most 1e-9 of the
 * largest count as zero). */
static void from_information(const gbp_real ref[3], const gbp_real eta[3], const gbp_real lam_in[9],
                             gbp_gauss *out) {
    gbp_real lam[9], w[3], v[9], wmax = 0, cut;
    int i, j, k;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) lam[3 * i + j] = (gbp_real)0.5 * (lam_in[3 * i + j] + lam_in[3 * j + i]);
    if (well_conditioned_inverse(lam, v)) { /* v holds lam^-1 here */
        for (i = 0; i < 3; i++) out->mean[i] = ref[i] + v[3 * i] * eta[0] + v[3 * i + 1] * eta[1] + v[3 * i + 2] * eta[2];
        memcpy(out->lam, lam, sizeof lam);
        return;
    }
    eig3(lam, w, v);
    if (w[0] < 0 || w[1] < 0 || w[2] < 0) {
        for (k = 0; k < 3; k++)
            if (w[k] < 0) w[k] = 0;
        for (i = 0; i < 3; i++)
            for (j = 0; j < 3; j++) {
                gbp_real s = 0;
                for (k = 0; k < 3; k++) s += v[3 * i + k] * w[k] * v[3 * j + k];
                lam[3 * i + j] = s;
            }
    }
    for (k = 0; k < 3; k++)
        if (R_FABS(w[k]) > wmax) wmax = R_FABS(w[k]);
    cut = PINV_RCOND * wmax;
    for (i = 0; i < 3; i++) out->mean[i] = ref[i];
    for (k = 0; k < 3; k++) {
        gbp_real c;
        if (!(R_FABS(w[k]) > cut)) continue;
        c = (v[k] * eta[0] + v[3 + k] * eta[1] + v[6 + k] * eta[2]) / w[k];
        for (i = 0; i < 3; i++) out->mean[i] += v[3 * i + k] * c;
    }
    memcpy(out->lam, lam, sizeof lam);
}

/* belief / msg, msg's heading unwrapped next to msg_at; the result's next to the belief's */
static void subtract_at(const gbp_gauss *belief, const gbp_gauss *msg, gbp_real msg_at, gbp_gauss *out) {
    gbp_real lam[9], eta[3], ref[3];
    int i;
    if (msg == NULL) {
        *out = *belief;
        return;
    }
    memcpy(ref, belief->mean, sizeof ref);
    for (i = 0; i < 9; i++) lam[i] = belief->lam[i] - msg->lam[i];
    eta_about(msg, msg_at, ref, eta);
    for (i = 0; i < 3; i++) eta[i] = -eta[i];
    from_information(ref, eta, lam, out);
}

void gbp_subtract(const gbp_gauss *belief, const gbp_gauss *msg, gbp_gauss *out) {
    subtract_at(belief, msg, msg != NULL ? msg->mean[2] : 0, out);
}

/* ---- storage: upper triangles ---------------------------------------------------------- */

static void pack_info3(const gbp_real a[9], gbp_real u[6]) {
    u[0] = a[0];
    u[1] = (gbp_real)0.5 * (a[1] + a[3]);
    u[2] = (gbp_real)0.5 * (a[2] + a[6]);
    u[3] = a[4];
    u[4] = (gbp_real)0.5 * (a[5] + a[7]);
    u[5] = a[8];
}

static void unpack_info3(const gbp_real u[6], gbp_real a[9]) {
    a[0] = u[0];
    a[1] = a[3] = u[1];
    a[2] = a[6] = u[2];
    a[4] = u[3];
    a[5] = a[7] = u[4];
    a[8] = u[5];
}

static void pack(const gbp_gauss *g, gbp_real at, gbp_packed *p) {
    memcpy(p->mean, g->mean, sizeof p->mean);
    p->at = at;
    pack_info3(g->lam, p->lam6);
}

void gbp_unpack(const gbp_packed *p, gbp_gauss *g) {
    memcpy(g->mean, p->mean, sizeof g->mean);
    unpack_info3(p->lam6, g->lam);
}

/* ---- tables ---------------------------------------------------------------------------- */

static int find_var(const gbp_node *n, gbp_key key) {
    int i;
    for (i = 0; i < n->n_vars; i++)
        if (n->vars[i].key == key) return i;
    return -1;
}

static int find_factor(const gbp_node *n, gbp_fid fid) {
    int i;
    for (i = 0; i < n->n_factors; i++)
        if (n->factors[i].fid == fid) return i;
    return -1;
}

static int find_remote(const gbp_node *n, gbp_key key) {
    int i;
    for (i = 0; i < n->n_remote; i++)
        if (n->remote[i].key == key) return i;
    return -1;
}

static int find_v2f(const gbp_node *n, gbp_fid fid, gbp_key key) {
    int i;
    for (i = 0; i < n->n_v2f; i++)
        if (n->v2f_in[i].fid == fid && n->v2f_in[i].key == key) return i;
    return -1;
}

static int find_f2v(const gbp_node *n, gbp_fid fid, gbp_key key) {
    int i;
    for (i = 0; i < n->n_f2v; i++)
        if (n->f2v_in[i].fid == fid && n->f2v_in[i].key == key) return i;
    return -1;
}

const gbp_var *gbp_find_var(const gbp_node *n, gbp_key key) {
    int i = find_var(n, key);
    return i < 0 ? NULL : &n->vars[i];
}

static void set_ridge_belief(gbp_var *v) {
    int i;
    memcpy(v->belief.mean, v->x0, sizeof v->x0);
    v->belief.at = v->x0[2];
    for (i = 0; i < 6; i++) v->belief.lam6[i] = (i == 0 || i == 3 || i == 5) ? VAR_RIDGE : 0;
}

int gbp_get_belief(const gbp_node *n, gbp_key key, gbp_gauss *belief, gbp_real x0[3]) {
    int i = find_var(n, key);
    if (i < 0) return GBP_E_NOT_FOUND;
    gbp_unpack(&n->vars[i].belief, belief);
    if (x0 != NULL) memcpy(x0, n->vars[i].x0, 3 * sizeof x0[0]);
    return GBP_OK;
}

void gbp_init(gbp_node *n) {
    memset(n, 0, sizeof *n);
    n->max_step_m = (gbp_real)0.25;
    n->max_step_rad = (gbp_real)0.5;
}

int gbp_add_variable(gbp_node *n, gbp_key key, const gbp_real x0[3]) {
    int i = find_var(n, key);
    if (i < 0) {
        if (n->n_vars >= GBP_MAX_VARS) return GBP_E_FULL_VARS;
        i = n->n_vars++;
        n->vars[i].key = key;
    }
    memcpy(n->vars[i].x0, x0, sizeof n->vars[i].x0);
    set_ridge_belief(&n->vars[i]);
    return GBP_OK;
}

/* Insert or replace factor f (keys, type and parameters set; messages ignored). */
static int add_factor(gbp_node *n, const gbp_factor *f, const gbp_real *guess) {
    int i, t, need = 0, slot = find_factor(n, f->fid);
    gbp_factor *dst;
    for (t = 0; t < f->nkeys; t++) {
        if (find_var(n, f->keys[t]) >= 0 || find_remote(n, f->keys[t]) >= 0) continue;
        if (t == 1 && f->keys[1] == f->keys[0]) continue;
        if (guess == NULL) return GBP_E_NO_GUESS;
        need++;
    }
    if (n->n_remote + need > GBP_MAX_REMOTE_VARS) return GBP_E_FULL_REMOTE_VARS;
    if (slot < 0 && n->n_factors >= GBP_MAX_FACTORS) return GBP_E_FULL_FACTORS;
    if (slot < 0) {
        slot = n->n_factors++;
        dst = &n->factors[slot];
        *dst = *f;
        dst->has_f2v[0] = dst->has_f2v[1] = 0;
    } else {
        /* a replaced factor keeps its last message to a key it still has (the dict entry stays) */
        gbp_factor old = n->factors[slot];
        dst = &n->factors[slot];
        *dst = *f;
        for (t = 0; t < dst->nkeys; t++) {
            dst->has_f2v[t] = 0;
            for (i = 0; i < old.nkeys; i++)
                if (old.keys[i] == dst->keys[t] && old.has_f2v[i]) {
                    dst->has_f2v[t] = 1;
                    dst->f2v[t] = old.f2v[i];
                }
        }
    }
    for (t = 0; t < f->nkeys; t++) {
        gbp_remote_var *r;
        if (find_var(n, f->keys[t]) >= 0 || find_remote(n, f->keys[t]) >= 0) continue;
        r = &n->remote[n->n_remote++];
        r->key = f->keys[t];
        r->heard = 0;
        memcpy(r->x0, guess + 3 * t, sizeof r->x0);
    }
    return GBP_OK;
}

int gbp_add_prior(gbp_node *n, gbp_fid fid, gbp_key key, const gbp_real z[3], const gbp_real info[9],
                  const gbp_real *guess) {
    gbp_factor f;
    memset(&f, 0, sizeof f);
    f.fid = fid;
    f.type = GBP_PRIOR;
    f.nkeys = 1;
    f.keys[0] = key;
    memcpy(f.z, z, sizeof f.z);
    pack_info3(info, f.info6);
    return add_factor(n, &f, guess);
}

int gbp_add_between(gbp_node *n, gbp_fid fid, gbp_key a, gbp_key b, const gbp_real z[3], const gbp_real info[9],
                    const gbp_real *guess) {
    gbp_factor f;
    memset(&f, 0, sizeof f);
    f.fid = fid;
    f.type = GBP_BETWEEN;
    f.nkeys = 2;
    f.keys[0] = a;
    f.keys[1] = b;
    memcpy(f.z, z, sizeof f.z);
    pack_info3(info, f.info6);
    return add_factor(n, &f, guess);
}

int gbp_add_range_bearing(gbp_node *n, gbp_fid fid, gbp_key observer, gbp_key target, const gbp_real z[2],
                          const gbp_real info[4], const gbp_real offset[3], gbp_real huber_k, const gbp_real *guess) {
    gbp_factor f;
    memset(&f, 0, sizeof f);
    f.fid = fid;
    f.type = GBP_RANGE_BEARING;
    f.nkeys = 2;
    f.keys[0] = observer;
    f.keys[1] = target;
    f.z[0] = z[0];
    f.z[1] = z[1];
    f.info6[0] = info[0]; /* the 2x2 in the xx, xy, yy places of the 3x3 packing */
    f.info6[1] = (gbp_real)0.5 * (info[1] + info[2]);
    f.info6[3] = info[3];
    memcpy(f.offset, offset, sizeof f.offset);
    f.huber_k = huber_k;
    return add_factor(n, &f, guess);
}

static int in_keys(gbp_key k, const gbp_key *keys, int count) {
    int i;
    for (i = 0; i < count; i++)
        if (keys[i] == k) return 1;
    return 0;
}

static int in_fids(gbp_fid f, const gbp_fid *fids, int count) {
    int i;
    for (i = 0; i < count; i++)
        if (fids[i] == f) return 1;
    return 0;
}

/* Drop the entries of message table t (its count field `count`) whose key is gone or whose
 * factor is dead, keeping the order (one macro for the two message types). */
#define PRUNE(t, count, gone, n_gone, dead, n_dead)                                                 \
    do {                                                                                            \
        int i_, k_ = 0;                                                                             \
        for (i_ = 0; i_ < (count); i_++) {                                                          \
            if (in_keys((t)[i_].key, gone, n_gone) || in_fids((t)[i_].fid, dead, n_dead)) continue; \
            if (k_ != i_) (t)[k_] = (t)[i_];                                                        \
            k_++;                                                                                   \
        }                                                                                           \
        (count) = (uint16_t)k_;                                                                     \
    } while (0)

void gbp_remove_variables(gbp_node *n, const gbp_key *keys, int count) {
    gbp_fid dead[GBP_MAX_FACTORS];
    int i, k, t, n_dead = 0;
    for (i = 0, k = 0; i < n->n_vars; i++) {
        if (in_keys(n->vars[i].key, keys, count)) continue;
        if (k != i) n->vars[k] = n->vars[i];
        k++;
    }
    n->n_vars = (uint16_t)k;
    for (i = 0, k = 0; i < n->n_factors; i++) {
        gbp_factor *f = &n->factors[i];
        int hit = 0;
        for (t = 0; t < f->nkeys; t++) hit |= in_keys(f->keys[t], keys, count);
        if (hit) {
            dead[n_dead++] = f->fid;
            continue;
        }
        if (k != i) n->factors[k] = *f;
        k++;
    }
    n->n_factors = (uint16_t)k;
    PRUNE(n->v2f_in, n->n_v2f, keys, count, dead, n_dead);
    PRUNE(n->f2v_in, n->n_f2v, keys, count, dead, n_dead);
    for (i = 0, k = 0; i < n->n_remote; i++) {
        int used = 0, j;
        for (j = 0; j < n->n_factors && !used; j++)
            for (t = 0; t < n->factors[j].nkeys; t++) used |= n->factors[j].keys[t] == n->remote[i].key;
        if (!used) continue;
        if (k != i) n->remote[k] = n->remote[i];
        k++;
    }
    n->n_remote = (uint16_t)k;
}

/* ---- radio side ------------------------------------------------------------------------ */

/* A full table of received messages makes room for a new one by dropping the held message of
 * the oldest keyframe (the first held of those); a new message older than every held one is not
 * kept. Python: GBPNode._make_room. Returns whether the new message is to be kept. */
#define MAKE_ROOM(arr, count, key)                                                        \
    do {                                                                                   \
        int o_ = 0, i_;                                                                    \
        for (i_ = 1; i_ < (count); i_++)                                                   \
            if (GBP_KEY_FRAME((arr)[i_].key) < GBP_KEY_FRAME((arr)[o_].key)) o_ = i_;      \
        if (GBP_KEY_FRAME(key) < GBP_KEY_FRAME((arr)[o_].key)) return GBP_OK;              \
        memmove(&(arr)[o_], &(arr)[o_ + 1], (size_t)((count) - o_ - 1) * sizeof (arr)[0]); \
        (count)--;                                                                         \
    } while (0)


int gbp_receive_v2f(gbp_node *n, gbp_fid fid, gbp_key key, const gbp_gauss *msg) {
    int fi = find_factor(n, fid), ri, i;
    const gbp_factor *f;
    if (fi < 0 || find_var(n, key) >= 0) return GBP_OK;
    f = &n->factors[fi];
    if (!in_keys(key, f->keys, f->nkeys)) return GBP_OK;
    i = find_v2f(n, fid, key);
    if (i < 0) {
        if (n->n_v2f >= GBP_MAX_REMOTE_MSGS) MAKE_ROOM(n->v2f_in, n->n_v2f, key);
        i = n->n_v2f++;
        n->v2f_in[i].fid = fid;
        n->v2f_in[i].key = key;
    }
    pack(msg, msg->mean[2], &n->v2f_in[i].msg);
    ri = find_remote(n, key);
    if (ri >= 0 && !n->remote[ri].heard) memcpy(n->remote[ri].x0, msg->mean, sizeof n->remote[ri].x0);
    return GBP_OK;
}

void gbp_receive_belief(gbp_node *n, gbp_key key, const gbp_gauss *belief) {
    int ri = find_remote(n, key);
    gbp_remote_var *r;
    gbp_real th;
    if (ri < 0) return;
    r = &n->remote[ri];
    th = r->x0[2] + wrap_pm(belief->mean[2] - r->x0[2]);
    r->x0[0] = belief->mean[0];
    r->x0[1] = belief->mean[1];
    r->x0[2] = th;
    r->heard = 1;
}

int gbp_receive_f2v(gbp_node *n, gbp_fid fid, gbp_key key, const gbp_gauss *msg) {
    int i;
    if (find_var(n, key) < 0) return GBP_OK;
    i = find_f2v(n, fid, key);
    if (i < 0) {
        if (n->n_f2v >= GBP_MAX_REMOTE_MSGS) MAKE_ROOM(n->f2v_in, n->n_f2v, key);
        i = n->n_f2v++;
        n->f2v_in[i].fid = fid;
        n->f2v_in[i].key = key;
        n->f2v_in[i].absorbed = 0;
    }
    pack(msg, msg->mean[2], &n->f2v_in[i].msg); /* an absorbed message stays absorbed_msg until the next beliefs */
    return GBP_OK;
}

/* ---- factors (factors.py) -------------------------------------------------------------- */

/* J (m x 6, row-major, 3 columns per key), r (m), W (m x m) at the points pts (nkeys x 3);
 * returns m. */
static int linearize(const gbp_factor *f, const gbp_real pts[2][3], gbp_real j[18], gbp_real r[3],
                     gbp_real w[9]) {
    int i;
    memset(j, 0, 18 * sizeof j[0]);
    if (f->type == GBP_PRIOR) {
        for (i = 0; i < 3; i++) {
            j[6 * i + i] = 1;
            r[i] = f->z[i] - pts[0][i];
        }
        r[2] = wrap_angle(r[2]);
        unpack_info3(f->info6, w);
        return 3;
    }
    if (f->type == GBP_BETWEEN) {
        const gbp_real *a = pts[0], *b = pts[1];
        gbp_real c = R_COS(a[2]), s = R_SIN(a[2]), d0, d1;
        gbp_real ex = b[0] - a[0], ey = b[1] - a[1];
        d0 = c * ex + s * ey;
        d1 = -s * ex + c * ey;
        /* rows x, y: -rt, (d1, -d0), rt; row theta: -1 at theta_a, +1 at theta_b */
        j[0] = -c;
        j[1] = -s;
        j[2] = d1;
        j[3] = c;
        j[4] = s;
        j[6] = s;
        j[7] = -c;
        j[8] = -d0;
        j[9] = -s;
        j[10] = c;
        j[14] = -1;
        j[17] = 1;
        r[0] = f->z[0] - d0;
        r[1] = f->z[1] - d1;
        r[2] = wrap_angle(f->z[2] - (b[2] - a[2]));
        unpack_info3(f->info6, w);
        return 3;
    }
    {
        const gbp_real *xo = pts[0], *xt = pts[1], *off = f->offset;
        gbp_real ca = R_COS(xo[2]), sa = R_SIN(xo[2]);
        gbp_real v0 = ca * off[0] - sa * off[1], v1 = sa * off[0] + ca * off[1];
        gbp_real th = xo[2] + off[2], c = R_COS(th), s = R_SIN(th);
        gbp_real ex = xt[0] - xo[0] - v0, ey = xt[1] - xo[1] - v1;
        gbp_real d0 = c * ex + s * ey, d1 = -s * ex + c * ey;
        gbp_real rng = R_HYPOT(d0, d1), dd[12], dh[4], rr2, mahal, wt;
        int a, k;
        if (rng < MIN_RANGE_M) { /* bodies overlapping: no information */
            r[0] = r[1] = 0;
            for (i = 0; i < 4; i++) w[i] = 0;
            return 2;
        }
        /* d wrt (xo, xt), 2 x 6: -rt, (d1, -d0) - rt (-v1, v0), rt, 0 */
        memset(dd, 0, sizeof dd);
        dd[0] = -c;
        dd[1] = -s;
        dd[2] = d1 - (c * -v1 + s * v0);
        dd[3] = c;
        dd[4] = s;
        dd[6] = s;
        dd[7] = -c;
        dd[8] = -d0 - (-s * -v1 + c * v0);
        dd[9] = -s;
        dd[10] = c;
        dh[0] = d0 / rng;
        dh[1] = d1 / rng;
        dh[2] = -d1 / (rng * rng);
        dh[3] = d0 / (rng * rng);
        for (a = 0; a < 2; a++)
            for (k = 0; k < 6; k++) j[6 * a + k] = dh[2 * a] * dd[k] + dh[2 * a + 1] * dd[6 + k];
        r[0] = f->z[0] - rng;
        r[1] = wrap_angle(f->z[1] - R_ATAN2(d1, d0));
        w[0] = f->info6[0];
        w[1] = w[2] = f->info6[1];
        w[3] = f->info6[3];
        rr2 = r[0] * (w[0] * r[0] + w[1] * r[1]) + r[1] * (w[2] * r[0] + w[3] * r[1]);
        mahal = R_SQRT(rr2 > 0 ? rr2 : 0);
        wt = (f->huber_k < 0 || mahal <= f->huber_k) ? 1 : f->huber_k / mahal;
        for (i = 0; i < 4; i++) w[i] *= wt;
        return 2;
    }
}

/* ---- message passing (gbp.py) ---------------------------------------------------------- */

static const gbp_real *point(const gbp_node *n, gbp_key key) {
    int i = find_var(n, key);
    if (i >= 0) return n->vars[i].x0;
    i = find_remote(n, key);
    return i >= 0 ? n->remote[i].x0 : NULL;
}

/* The variable-to-factor message into factor f's key slot t: an own variable's belief without
 * f's last message to it, a remote variable's last received v2f; 0 if there is none. *at: the
 * heading its mean's heading is unwrapped next to. */
static int incoming(const gbp_node *n, const gbp_factor *f, int t, gbp_gauss *out, gbp_real *at) {
    int i = find_var(n, f->keys[t]);
    if (i >= 0) {
        gbp_gauss b, m;
        gbp_unpack(&n->vars[i].belief, &b);
        if (f->has_f2v[t]) gbp_unpack(&f->f2v[t], &m);
        subtract_at(&b, f->has_f2v[t] ? &m : NULL, f->f2v[t].at, out);
        *at = b.mean[2];
        return 1;
    }
    i = find_v2f(n, f->fid, f->keys[t]);
    if (i < 0) return 0;
    gbp_unpack(&n->v2f_in[i].msg, out);
    *at = n->v2f_in[i].msg.at;
    return 1;
}

static void update_factor(gbp_node *n, gbp_factor *f) {
    gbp_real pts[2][3], j[18], r[3], w[9], jtw[18], lam_f[36], eta_f[6];
    gbp_gauss inc[2], out[2];
    gbp_real inc_at[2] = {0, 0};
    int has_inc[2] = {0, 0}, m, nk = f->nkeys, cols = 3 * nk, a, b, k, t;
    for (t = 0; t < nk; t++) memcpy(pts[t], point(n, f->keys[t]), sizeof pts[t]);
    m = linearize(f, (const gbp_real(*)[3])pts, j, r, w);
    /* lam_f = (J^T W) J, eta_f = (J^T W) r */
    for (a = 0; a < cols; a++)
        for (b = 0; b < m; b++) {
            gbp_real s = 0;
            for (k = 0; k < m; k++) s += j[6 * k + a] * w[m * k + b];
            jtw[m * a + b] = s;
        }
    for (a = 0; a < cols; a++) {
        gbp_real s = 0;
        for (b = 0; b < cols; b++) {
            gbp_real q = 0;
            for (k = 0; k < m; k++) q += jtw[m * a + k] * j[6 * k + b];
            lam_f[cols * a + b] = q;
        }
        for (k = 0; k < m; k++) s += jtw[m * a + k] * r[k];
        eta_f[a] = s;
    }
    if (nk == 1) {
        from_information(pts[0], eta_f, lam_f, &out[0]);
    } else {
        for (t = 0; t < 2; t++) has_inc[t] = incoming(n, f, t, &inc[t], &inc_at[t]);
        for (t = 0; t < 2; t++) {
            int o = 1 - t;
            gbp_real loo[9], lto[9], rhs[12], lt[9], et[3], eo[3], tr;
            for (a = 0; a < 3; a++)
                for (b = 0; b < 3; b++) {
                    loo[3 * a + b] = lam_f[6 * (3 * o + a) + 3 * o + b];
                    lto[3 * a + b] = lam_f[6 * (3 * t + a) + 3 * o + b];
                }
            for (a = 0; a < 3; a++) eo[a] = eta_f[3 * o + a];
            if (has_inc[o]) {
                gbp_real e[3];
                eta_about(&inc[o], inc_at[o], pts[o], e);
                for (a = 0; a < 9; a++) loo[a] += inc[o].lam[a];
                for (a = 0; a < 3; a++) eo[a] += e[a];
            }
            tr = loo[0] + loo[4] + loo[8];
            if (!(tr > (gbp_real)1e-30)) tr = (gbp_real)1e-30;
            for (a = 0; a < 3; a++) {
                loo[4 * a] += SCHUR_RIDGE * tr;
                for (b = 0; b < 3; b++) rhs[4 * a + b] = lto[3 * b + a]; /* lto^T */
                rhs[4 * a + 3] = eo[a];
            }
            solve3x4(loo, rhs);
            for (a = 0; a < 3; a++) {
                gbp_real s = eta_f[3 * t + a];
                for (k = 0; k < 3; k++) s -= lto[3 * a + k] * rhs[4 * k + 3];
                et[a] = s;
                for (b = 0; b < 3; b++) {
                    gbp_real q = lam_f[6 * (3 * t + a) + 3 * t + b];
                    for (k = 0; k < 3; k++) q -= lto[3 * a + k] * rhs[4 * k + b];
                    lt[3 * a + b] = q;
                }
            }
            from_information(pts[t], et, lt, &out[t]);
        }
    }
    for (t = 0; t < nk; t++) {
        pack(&out[t], pts[t][2], &f->f2v[t]); /* computed at the linearization point */
        f->has_f2v[t] = 1;
    }
}

static void update_beliefs(gbp_node *n) {
    int v, i, t, k;
    for (i = 0; i < n->n_f2v; i++) n->f2v_in[i].absorbed = 0;
    for (i = 0; i < n->n_f2v; i++)
        if (find_var(n, n->f2v_in[i].key) >= 0) {
            n->f2v_in[i].absorbed = 1;
            n->f2v_in[i].absorbed_msg = n->f2v_in[i].msg;
        }
    for (v = 0; v < n->n_vars; v++) {
        gbp_var *x = &n->vars[v];
        gbp_real ref[3], eta[3] = {0, 0, 0}, lam[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0}, step[3], e[3], sc, h;
        gbp_gauss b, m;
        memcpy(ref, x->x0, sizeof ref);
        for (i = 0; i < n->n_factors; i++) {
            const gbp_factor *f = &n->factors[i];
            for (t = 0; t < f->nkeys; t++) {
                if (f->keys[t] != x->key || !f->has_f2v[t]) continue;
                gbp_unpack(&f->f2v[t], &m);
                eta_about(&m, f->f2v[t].at, ref, e);
                for (k = 0; k < 3; k++) eta[k] += e[k];
                for (k = 0; k < 9; k++) lam[k] += m.lam[k];
            }
        }
        for (i = 0; i < n->n_f2v; i++) {
            if (n->f2v_in[i].key != x->key) continue;
            gbp_unpack(&n->f2v_in[i].msg, &m);
            eta_about(&m, n->f2v_in[i].msg.at, ref, e);
            for (k = 0; k < 3; k++) eta[k] += e[k];
            for (k = 0; k < 9; k++) lam[k] += m.lam[k];
        }
        for (k = 0; k < 3; k++) lam[4 * k] += VAR_RIDGE;
        from_information(ref, eta, lam, &b);
        b.mean[2] = wrap_pm(b.mean[2]);
        pack(&b, b.mean[2], &x->belief);
        step[0] = b.mean[0] - ref[0];
        step[1] = b.mean[1] - ref[1];
        step[2] = wrap_pm(b.mean[2] - ref[2]);
        /* trust region: a badly determined variable moves its linearization point slowly */
        h = R_HYPOT(step[0], step[1]);
        sc = n->max_step_m / (h > (gbp_real)1e-30 ? h : (gbp_real)1e-30);
        if (sc > 1) sc = 1;
        h = R_FABS(step[2]);
        h = n->max_step_rad / (h > (gbp_real)1e-30 ? h : (gbp_real)1e-30);
        if (h < sc) sc = h;
        for (k = 0; k < 3; k++) x->x0[k] = ref[k] + sc * step[k];
        x->x0[2] = wrap_pm(x->x0[2]);
    }
}

void gbp_iterate(gbp_node *n, int iterations) {
    int it, i;
    for (it = 0; it < iterations; it++) {
        for (i = 0; i < n->n_factors; i++) update_factor(n, &n->factors[i]);
        update_beliefs(n);
    }
}

/* ---- outgoing -------------------------------------------------------------------------- */

void gbp_outgoing_f2v(const gbp_node *n, gbp_emit_fn emit, void *ctx) {
    int i, t;
    for (i = 0; i < n->n_factors; i++) {
        const gbp_factor *f = &n->factors[i];
        for (t = 0; t < f->nkeys; t++)
            if (f->has_f2v[t] && find_var(n, f->keys[t]) < 0) {
                gbp_gauss m;
                gbp_unpack(&f->f2v[t], &m);
                emit(ctx, f->fid, f->keys[t], &m);
            }
    }
}

void gbp_outgoing_v2f(const gbp_node *n, gbp_emit_fn emit, void *ctx) {
    int i;
    for (i = 0; i < n->n_f2v; i++) {
        const gbp_f2v_in *m = &n->f2v_in[i];
        gbp_gauss out, b, a;
        int v;
        if (!m->absorbed) continue;
        v = find_var(n, m->key);
        if (v < 0) continue;
        gbp_unpack(&n->vars[v].belief, &b);
        gbp_unpack(&m->absorbed_msg, &a);
        subtract_at(&b, &a, m->absorbed_msg.at, &out);
        emit(ctx, m->fid, m->key, &out);
    }
}

void gbp_outgoing_beliefs(const gbp_node *n, gbp_emit_fn emit, void *ctx) {
    /* ascending keys among the absorbed messages' variables: repeatedly the next larger one */
    int have_last = 0, i;
    gbp_key last = 0;
    for (;;) {
        int best = -1;
        for (i = 0; i < n->n_f2v; i++) {
            gbp_key k = n->f2v_in[i].key;
            if (!n->f2v_in[i].absorbed || (have_last && k <= last)) continue;
            if (best < 0 || k < n->f2v_in[best].key) best = i;
        }
        if (best < 0) return;
        last = n->f2v_in[best].key;
        have_last = 1;
        i = find_var(n, last);
        if (i >= 0) {
            gbp_gauss b;
            gbp_unpack(&n->vars[i].belief, &b);
            emit(ctx, 0, last, &b);
        }
    }
}

/* ---- placement ------------------------------------------------------------------------- */

int gbp_place_variable(gbp_node *n, gbp_key key, const gbp_real x[3]) {
    int i = find_var(n, key);
    if (i < 0) return GBP_E_NOT_FOUND;
    memcpy(n->vars[i].x0, x, sizeof n->vars[i].x0);
    set_ridge_belief(&n->vars[i]);
    return GBP_OK;
}

void gbp_clear_factor_messages(gbp_node *n) {
    int i;
    for (i = 0; i < n->n_factors; i++) n->factors[i].has_f2v[0] = n->factors[i].has_f2v[1] = 0;
}

int gbp_set_prior_z(gbp_node *n, gbp_fid fid, const gbp_real z[3]) {
    int i = find_factor(n, fid);
    if (i < 0 || n->factors[i].type != GBP_PRIOR) return GBP_E_NOT_FOUND;
    memcpy(n->factors[i].z, z, sizeof n->factors[i].z);
    return GBP_OK;
}

int gbp_set_remote_point(gbp_node *n, gbp_key key, const gbp_real x[3]) {
    int i = find_remote(n, key);
    if (i < 0) return GBP_E_NOT_FOUND;
    memcpy(n->remote[i].x0, x, sizeof n->remote[i].x0);
    return GBP_OK;
}
