/* Host unit tests of gbp_core on graphs whose answers are known in closed form. Exit status 0
 * only if every check passed. (The line-by-line agreement with the Python GBPNode is checked by
 * replay_gbp on recorded runs.) */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "../core/gbp_core.h"

static int failures = 0, checks = 0;
#define CHECK(cond)                                                                  \
    do {                                                                             \
        checks++;                                                                    \
        if (!(cond)) {                                                               \
            failures++;                                                              \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                            \
    } while (0)

static gbp_node node;
static const double PI_ = 3.14159265358979323846;

static void diag3(double a, double b, double c, gbp_real m[9]) {
    int i;
    for (i = 0; i < 9; i++) m[i] = 0;
    m[0] = a;
    m[4] = b;
    m[8] = c;
}

/* inverse of a symmetric positive definite 3x3 (cofactors) */
static void inv3(const gbp_real a[9], double out[9]) {
    double c[9], det;
    int i;
    c[0] = a[4] * a[8] - a[5] * a[7];
    c[1] = a[2] * a[7] - a[1] * a[8];
    c[2] = a[1] * a[5] - a[2] * a[4];
    c[3] = a[5] * a[6] - a[3] * a[8];
    c[4] = a[0] * a[8] - a[2] * a[6];
    c[5] = a[2] * a[3] - a[0] * a[5];
    c[6] = a[3] * a[7] - a[4] * a[6];
    c[7] = a[1] * a[6] - a[0] * a[7];
    c[8] = a[0] * a[4] - a[1] * a[3];
    det = a[0] * c[0] + a[1] * c[3] + a[2] * c[6];
    for (i = 0; i < 9; i++) out[i] = c[i] / det;
}

/* A chain x0 - x1 - ... - x4 (a tree): prior at the origin, odometry 1 m forward with a
 * 0.3 rad turn per step, initial guesses off. GBP on a tree is exact: the means converge to
 * the composed odometry and the heading variance (linear in the factors) to 1/p + k/q. */
static void test_chain_is_exact(void) {
    gbp_real z[3] = {1.0, 0.0, 0.3}, prior[9], odo[9], zero[3] = {0, 0, 0};
    double px = 0, py = 0, pth = 0, cov[9];
    int k;
    gbp_init(&node);
    diag3(1e4, 1e4, 1e2, prior);
    diag3(1e4, 1e4, 4e2, odo);
    for (k = 0; k < 5; k++) {
        gbp_real g[3] = {0.8 * k, 0.1 * k, 0.0};
        CHECK(gbp_add_variable(&node, GBP_KEY(2, k), g) == GBP_OK);
    }
    CHECK(gbp_add_prior(&node, 100, GBP_KEY(2, 0), zero, prior, NULL) == GBP_OK);
    for (k = 0; k < 4; k++)
        CHECK(gbp_add_between(&node, 200 + k, GBP_KEY(2, k), GBP_KEY(2, k + 1), z, odo, NULL) == GBP_OK);
    gbp_iterate(&node, 60);
    for (k = 0; k < 5; k++) {
        const gbp_var *v = gbp_find_var(&node, GBP_KEY(2, k));
        CHECK(v != NULL);
        if (v == NULL) continue;
        CHECK(fabs(v->belief.mean[0] - px) < 1e-9 && fabs(v->belief.mean[1] - py) < 1e-9);
        CHECK(fabs(v->belief.mean[2] - pth) < 1e-9);
        CHECK(fabs(v->x0[0] - px) < 1e-9 && fabs(v->x0[2] - pth) < 1e-9);
        {
            gbp_gauss b;
            CHECK(gbp_get_belief(&node, GBP_KEY(2, k), &b, NULL) == GBP_OK);
            inv3(b.lam, cov);
        }
        /* heading variance: 1/100 + k/400; the ridges take off 6.8e-6 relative at most (the
         * Python GBPNode gives the same 0.0099999321497 at k = 0) */
        CHECK(fabs(cov[8] - (0.01 + k / 400.0)) < 1e-5 * (0.01 + k / 400.0));
        px += cos(pth) * z[0] - sin(pth) * z[1];
        py += sin(pth) * z[0] + cos(pth) * z[1];
        pth += z[2];
    }
}

/* Odometry across +-pi: the belief's heading is wrapped to [-pi, pi). */
static void test_heading_wraps(void) {
    gbp_real a[3] = {0, 0, 3.1}, b[3] = {1, 0, 3.1}, z[3] = {0.5, 0.0, 0.1}, prior[9], odo[9];
    const gbp_var *v;
    double want = 3.2 - 2 * PI_;
    gbp_init(&node);
    diag3(1e6, 1e6, 1e6, prior);
    diag3(1e4, 1e4, 1e4, odo);
    gbp_add_variable(&node, GBP_KEY(2, 0), a);
    gbp_add_variable(&node, GBP_KEY(2, 1), b);
    gbp_add_prior(&node, 1, GBP_KEY(2, 0), a, prior, NULL);
    gbp_add_between(&node, 2, GBP_KEY(2, 0), GBP_KEY(2, 1), z, odo, NULL);
    gbp_iterate(&node, 1);
    v = gbp_find_var(&node, GBP_KEY(2, 1));
    CHECK(v != NULL && v->belief.mean[2] >= -PI_ && v->belief.mean[2] < -3.0); /* 3.197 wrapped */
    gbp_iterate(&node, 29);
    CHECK(v != NULL && fabs(v->belief.mean[2] - want) < 1e-9);
    CHECK(v != NULL && v->belief.mean[2] >= -PI_ && v->belief.mean[2] < PI_);
    CHECK(v != NULL && fabs(v->belief.mean[0] - 0.5 * cos(3.1)) < 1e-9 && fabs(v->belief.mean[1] - 0.5 * sin(3.1)) < 1e-9);
}

typedef struct {
    int count;
    gbp_fid fid;
    gbp_key key;
    gbp_gauss msg;
} grab_t;

static void grab(void *ctx, gbp_fid fid, gbp_key key, const gbp_gauss *msg) {
    grab_t *g = (grab_t *)ctx;
    g->count++;
    g->fid = fid;
    g->key = key;
    g->msg = *msg;
}

/* A detection from a well-known observer: its message to the remote target puts the target
 * at sensor + range (cos, sin)(heading + bearing) and says nothing about the target's heading. */
static void test_detection_message(void) {
    gbp_real xo[3] = {1.0, 2.0, 0.5}, prior[9], z[2] = {0.8, 0.4}, info[4] = {400, 0, 0, 2000};
    gbp_real off[3] = {0.1, 0.0, 0.2}, guess[6] = {0, 0, 0, 1.5, 2.5, 0.0};
    double sx, sy, sth, tx, ty;
    grab_t g;
    memset(&g, 0, sizeof g);
    gbp_init(&node);
    diag3(1e8, 1e8, 1e8, prior);
    gbp_add_variable(&node, GBP_KEY(2, 0), xo);
    gbp_add_prior(&node, 1, GBP_KEY(2, 0), xo, prior, NULL);
    CHECK(gbp_add_range_bearing(&node, 2, GBP_KEY(2, 0), GBP_KEY(3, 0), z, info, off, -1, NULL) == GBP_E_NO_GUESS);
    CHECK(node.n_factors == 1 && node.n_remote == 0);
    CHECK(gbp_add_range_bearing(&node, 2, GBP_KEY(2, 0), GBP_KEY(3, 0), z, info, off, -1, guess) == GBP_OK);
    CHECK(node.n_remote == 1);
    gbp_iterate(&node, 5);
    /* the point moves to the target's prediction only through received messages: iterate
     * relinearizes at the guess; set it at the answer and iterate again */
    sx = xo[0] + cos(xo[2]) * off[0] - sin(xo[2]) * off[1];
    sy = xo[1] + sin(xo[2]) * off[0] + cos(xo[2]) * off[1];
    sth = xo[2] + off[2];
    tx = sx + z[0] * cos(sth + z[1]);
    ty = sy + z[0] * sin(sth + z[1]);
    {
        gbp_real at[3] = {tx, ty, 0.0};
        CHECK(gbp_set_remote_point(&node, GBP_KEY(3, 0), at) == GBP_OK);
    }
    gbp_iterate(&node, 1);
    gbp_outgoing_f2v(&node, grab, &g);
    CHECK(g.count == 1 && g.fid == 2 && g.key == GBP_KEY(3, 0));
    CHECK(fabs(g.msg.mean[0] - tx) < 1e-9 && fabs(g.msg.mean[1] - ty) < 1e-9);
    CHECK(g.msg.lam[8] == 0 && g.msg.lam[2] == 0 && g.msg.lam[5] == 0); /* heading: no information */
    /* position information: range along the line of sight, (range * bearing) across it */
    {
        double ux = cos(sth + z[1]), uy = sin(sth + z[1]);
        double along = ux * (g.msg.lam[0] * ux + g.msg.lam[1] * uy) + uy * (g.msg.lam[3] * ux + g.msg.lam[4] * uy);
        double across = uy * (g.msg.lam[0] * uy - g.msg.lam[1] * ux) - ux * (g.msg.lam[3] * uy - g.msg.lam[4] * ux);
        CHECK(fabs(along - 400) < 1e-3 * 400);
        CHECK(fabs(across - 2000 / (z[0] * z[0])) < 1e-3 * 2000 / (z[0] * z[0]));
    }
}

/* A target straight behind the sensor: measured bearing just under pi, predicted just over -pi;
 * the residual is the small difference, not 2 pi. */
static void test_bearing_residual_wraps(void) {
    gbp_real xo[3] = {0, 0, 0}, prior[9], z[2] = {1.0, 3.14059265358979}, info[4] = {100, 0, 0, 1000};
    gbp_real off[3] = {0, 0, 0}, guess[6] = {0, 0, 0, -1.0, -0.001, 0.0};
    grab_t g;
    memset(&g, 0, sizeof g);
    gbp_init(&node);
    diag3(1e8, 1e8, 1e8, prior);
    gbp_add_variable(&node, GBP_KEY(2, 0), xo);
    gbp_add_prior(&node, 1, GBP_KEY(2, 0), xo, prior, NULL);
    gbp_add_range_bearing(&node, 2, GBP_KEY(2, 0), GBP_KEY(3, 0), z, info, off, -1, guess);
    gbp_iterate(&node, 3);
    gbp_outgoing_f2v(&node, grab, &g);
    /* the measurement puts the target at (cos, sin)(3.1406) = (-1.0, +0.001) */
    CHECK(g.count == 1 && fabs(g.msg.mean[0] + 1.0) < 1e-5 && fabs(g.msg.mean[1] - 0.001) < 1e-5);
}

/* belief / belief has no information; belief / nothing is the belief. */
static void test_subtract(void) {
    gbp_gauss b, out;
    int i;
    b.mean[0] = 1;
    b.mean[1] = -2;
    b.mean[2] = 3.0;
    diag3(50, 60, 70, b.lam);
    b.lam[1] = b.lam[3] = 10;
    gbp_subtract(&b, &b, &out);
    for (i = 0; i < 9; i++) CHECK(fabs(out.lam[i]) < 1e-12);
    gbp_subtract(&b, NULL, &out);
    CHECK(memcmp(&out, &b, sizeof b) == 0);
}

/* A variable pulled 10 m away moves its linearization point by exactly the 0.25 m trust region
 * per iteration. */
static void test_trust_region(void) {
    gbp_real x[3] = {0, 0, 0}, far[3] = {10, 0, 0}, prior[9];
    const gbp_var *v;
    gbp_init(&node);
    diag3(1e4, 1e4, 1e4, prior);
    gbp_add_variable(&node, GBP_KEY(2, 0), x);
    gbp_add_prior(&node, 1, GBP_KEY(2, 0), far, prior, NULL);
    gbp_iterate(&node, 1);
    v = gbp_find_var(&node, GBP_KEY(2, 0));
    CHECK(v != NULL && fabs(v->x0[0] - 0.25) < 1e-12 && fabs(v->belief.mean[0] - 10) < 1e-6);
    gbp_iterate(&node, 3);
    CHECK(v != NULL && fabs(v->x0[0] - 1.0) < 1e-12);
}

/* Full tables refuse with their code and leave the node as it was; removal prunes factors,
 * messages and remote variables no factor uses. */
static void test_limits_and_removal(void) {
    gbp_real x[3] = {0, 0, 0}, z[3] = {0, 0, 0}, info[9], zr[2] = {1, 0}, ir[4] = {1, 0, 0, 1}, g[6] = {0};
    gbp_gauss m;
    int k, st = GBP_OK;
    gbp_key gone[1];
    gbp_init(&node);
    diag3(1, 1, 1, info);
    for (k = 0; k < GBP_MAX_VARS; k++) st |= gbp_add_variable(&node, GBP_KEY(2, k), x);
    CHECK(st == GBP_OK);
    CHECK(gbp_add_variable(&node, GBP_KEY(2, 999), x) == GBP_E_FULL_VARS && node.n_vars == GBP_MAX_VARS);
    CHECK(gbp_add_variable(&node, GBP_KEY(2, 0), x) == GBP_OK); /* an existing key: reset in place */
    for (k = 0; k < GBP_MAX_FACTORS; k++) st |= gbp_add_prior(&node, 1000 + k, GBP_KEY(2, 0), z, info, NULL);
    CHECK(st == GBP_OK);
    CHECK(gbp_add_prior(&node, 5000, GBP_KEY(2, 1), z, info, NULL) == GBP_E_FULL_FACTORS);
    CHECK(node.n_factors == GBP_MAX_FACTORS);
    gbp_init(&node);
    gbp_add_variable(&node, GBP_KEY(2, 0), x);
    gbp_add_variable(&node, GBP_KEY(2, 1), x);
    for (k = 0; k < GBP_MAX_REMOTE_VARS; k++)
        st |= gbp_add_range_bearing(&node, 10 + k, GBP_KEY(2, k % 2), GBP_KEY(3, k), zr, ir, z, -1, g);
    CHECK(st == GBP_OK && node.n_remote == GBP_MAX_REMOTE_VARS);
    CHECK(gbp_add_range_bearing(&node, 9999, GBP_KEY(2, 0), GBP_KEY(4, 0), zr, ir, z, -1, g) == GBP_E_FULL_REMOTE_VARS);
    CHECK(node.n_factors == GBP_MAX_REMOTE_VARS);
    memset(&m, 0, sizeof m);
    for (k = 0; k < GBP_MAX_REMOTE_MSGS; k++) st |= gbp_receive_f2v(&node, 50000 + k, GBP_KEY(2, k % 2), &m);
    CHECK(st == GBP_OK && node.n_f2v == GBP_MAX_REMOTE_MSGS);
    /* full: a message of the oldest keyframe held replaces the first held of it */
    CHECK(gbp_receive_f2v(&node, 99999, GBP_KEY(2, 0), &m) == GBP_OK && node.n_f2v == GBP_MAX_REMOTE_MSGS);
    CHECK(node.f2v_in[0].fid == 50001 && node.f2v_in[GBP_MAX_REMOTE_MSGS - 1].fid == 99999);
    CHECK(gbp_receive_f2v(&node, 99998, GBP_KEY(7, 0), &m) == GBP_OK && node.n_f2v == GBP_MAX_REMOTE_MSGS);
    CHECK(gbp_receive_v2f(&node, 10, GBP_KEY(3, 0), &m) == GBP_OK && node.n_v2f == 1);
    CHECK(gbp_receive_v2f(&node, 10, GBP_KEY(3, 1), &m) == GBP_OK && node.n_v2f == 1); /* not that factor's key */
    gone[0] = GBP_KEY(2, 0);
    gbp_remove_variables(&node, gone, 1);
    CHECK(node.n_vars == 1 && node.vars[0].key == GBP_KEY(2, 1));
    CHECK(node.n_factors == GBP_MAX_REMOTE_VARS / 2 && node.n_remote == GBP_MAX_REMOTE_VARS / 2);
    CHECK(node.n_f2v == GBP_MAX_REMOTE_MSGS / 2 && node.n_v2f == 0);
    for (k = 0; k < node.n_factors; k++) CHECK(node.factors[k].keys[0] == GBP_KEY(2, 1));
    for (k = 0; k < node.n_remote; k++) CHECK(GBP_KEY_FRAME(node.remote[k].key) % 2 == 1);
}

int main(void) {
    test_chain_is_exact();
    test_heading_wraps();
    test_detection_message();
    test_bearing_residual_wraps();
    test_subtract();
    test_trust_region();
    test_limits_and_removal();
    printf("test_gbp_core: %d checks, %d failed\n", checks, failures);
    return failures == 0 ? 0 : 1;
}
