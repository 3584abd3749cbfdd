/* Replay a recorded Python GBPNode script (firmware/vectors/gen_gbp_vectors.py) through gbp_core
 * and compare every expectation after each iterate call.
 *
 * Usage: replay_gbp SCRIPT [TOL]
 * TOL (default 2e-6): the largest error allowed, relative per vector or matrix: a mean's or
 * an information matrix's max |c - p| / max(1, max |p|) (m and rad; m^-2, m^-1 rad^-1, rad^-2:
 * below 1 the error is absolute, as information under 1 m^-2 is a sigma over 1 m whose Schur
 * complements cancel terms of ~1e4). Prints the largest errors
 * seen, the number of checks, the time spent in gbp_iterate per iteration (us); exit 0 only if
 * every check passed and the structure (keys, message lists) matched exactly. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/gbp_core.h"

#ifdef REPLAY_M4
/* the Cortex-M4 harness (firmware/m4): SysTick ticks around gbp_iterate, printed raw */
#include "../m4/m4_timer.h"
#define TIMER_T uint64_t
#define TIMER_NOW(t) ((t) = m4_ticks())
#define TIMER_S(t0, t1) ((double)((t1) - (t0)))
#else
#include <time.h>
#define TIMER_T struct timespec
#define TIMER_NOW(t) clock_gettime(CLOCK_MONOTONIC, &(t))
#define TIMER_S(t0, t1) ((double)((t1).tv_sec - (t0).tv_sec) + 1e-9 * (double)((t1).tv_nsec - (t0).tv_nsec))
#endif

static gbp_node node;
static double tol = 2e-6, worst_mean = 0, worst_lam = 0, worst_mahal = 0;

/* sqrt((c - p)^T lam_p (c - p)) of a belief mean c against Python's (p, lam_p): the
 * disagreement in the belief's own standard deviations (heading difference wrapped) */
static void note_mahal(const gbp_real *c, const double *p, const double *lam) {
    double d[3], q = 0;
    int i, j;
    for (i = 0; i < 3; i++) d[i] = (double)c[i] - p[i];
    d[2] = fmod(d[2] + 3.0 * 3.14159265358979323846, 2.0 * 3.14159265358979323846) - 3.14159265358979323846;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) q += d[i] * lam[3 * i + j] * d[j];
    q = sqrt(q > 0 ? q : 0);
    if (q > worst_mahal) worst_mahal = q;
}
static long checks = 0, failures = 0, line_no = 0, iterations = 0, updates = 0;
static double iterate_s = 0;

static void fail(const char *what) {
    failures++;
    if (failures <= 10) fprintf(stderr, "line %ld: %s\n", line_no, what);
}

static double rd(FILE *f) {
    char tok[64];
    if (fscanf(f, "%63s", tok) != 1) {
        fprintf(stderr, "line %ld: truncated\n", line_no);
        exit(2);
    }
    return strtod(tok, NULL);
}

static long rl(FILE *f) { return (long)rd(f); }

static void rv(FILE *f, gbp_real *x, int count) {
    int i;
    for (i = 0; i < count; i++) x[i] = (gbp_real)rd(f);
}

static gbp_key rkey(FILE *f) {
    long r = rl(f), k = rl(f);
    return GBP_KEY(r, k);
}

static void rgauss(FILE *f, gbp_gauss *g) {
    rv(f, g->mean, 3);
    rv(f, g->lam, 9);
}

static void cmp_mean(const gbp_real *c, const double *p, int count, const char *what) {
    double scale = 1, err = 0;
    int i;
    for (i = 0; i < count; i++) scale = fabs(p[i]) > scale ? fabs(p[i]) : scale;
    for (i = 0; i < count; i++) err = fmax(err, fabs((double)c[i] - p[i]));
    err /= scale;
    checks++;
    if (err > worst_mean) worst_mean = err;
    if (!(err <= tol)) {
        char buf[128];
        snprintf(buf, sizeof buf, "%s differs: relative error %.3g", what, err);
        fail(buf);
    }
}

static void cmp_lam(const gbp_real *c, const double *p, const char *what) {
    double scale = 1, err = 0;
    int i;
    for (i = 0; i < 9; i++) scale = fmax(scale, fabs(p[i]));
    for (i = 0; i < 9; i++) err = fmax(err, fabs((double)c[i] - p[i]));
    err /= scale;
    checks++;
    if (err > worst_lam) worst_lam = err;
    if (!(err <= tol)) {
        char buf[128];
        snprintf(buf, sizeof buf, "%s information differs: relative error %.3g", what, err);
        fail(buf);
    }
}

#define MAX_OUT 128
typedef struct {
    gbp_fid fid;
    gbp_key key;
    gbp_gauss msg;
} out_msg;
typedef struct {
    int count;
    out_msg m[MAX_OUT];
} out_list;

static void collect(void *ctx, gbp_fid fid, gbp_key key, const gbp_gauss *msg) {
    out_list *l = (out_list *)ctx;
    if (l->count < MAX_OUT) {
        l->m[l->count].fid = fid;
        l->m[l->count].key = key;
        l->m[l->count].msg = *msg;
    }
    l->count++;
}

static out_list of2v, ov2f, obel;

static void check_status(int st) {
    if (st != GBP_OK) {
        char buf[64];
        snprintf(buf, sizeof buf, "gbp_core returned %d", st);
        fail(buf);
    }
}

static void expect(FILE *f) {
    char op[8];
    int vi = 0, fi = 0, ei = 0;
    of2v.count = ov2f.count = obel.count = 0;
    gbp_outgoing_f2v(&node, collect, &of2v);
    gbp_outgoing_v2f(&node, collect, &ov2f);
    gbp_outgoing_beliefs(&node, collect, &obel);
    for (;;) {
        double p[15];
        int i;
        if (fscanf(f, "%7s", op) != 1) {
            fail("truncated expectation");
            return;
        }
        line_no++;
        if (strcmp(op, "E") == 0) break;
        if (strcmp(op, "EX") == 0) {
            gbp_key k = rkey(f);
            for (i = 0; i < 15; i++) p[i] = rd(f);
            if (vi >= node.n_vars || node.vars[vi].key != k) {
                fail("own variables differ");
            } else {
                gbp_gauss b;
                gbp_unpack(&node.vars[vi].belief, &b);
                cmp_mean(node.vars[vi].x0, p, 3, "linearization point");
                cmp_mean(b.mean, p + 3, 3, "belief mean");
                note_mahal(b.mean, p + 3, p + 6);
                cmp_lam(b.lam, p + 6, "belief");
            }
            vi++;
        } else if (strcmp(op, "EF") == 0 || strcmp(op, "EV") == 0) {
            out_list *l = op[1] == 'F' ? &of2v : &ov2f;
            int *idx = op[1] == 'F' ? &fi : &ei;
            gbp_fid fid = (gbp_fid)rl(f);
            gbp_key k = rkey(f);
            for (i = 0; i < 12; i++) p[i] = rd(f);
            if (*idx >= l->count || *idx >= MAX_OUT || l->m[*idx].fid != fid || l->m[*idx].key != k) {
                fail(op[1] == 'F' ? "outgoing f2v list differs" : "outgoing v2f list differs");
            } else {
                cmp_mean(l->m[*idx].msg.mean, p, 3, op[1] == 'F' ? "f2v mean" : "v2f mean");
                cmp_lam(l->m[*idx].msg.lam, p + 3, op[1] == 'F' ? "f2v" : "v2f");
            }
            (*idx)++;
        } else if (strcmp(op, "EB") == 0) {
            /* the keys to the end of the line */
            int c, bi = 0;
            for (;;) {
                long r, k;
                while ((c = fgetc(f)) == ' ') {
                }
                if (c == '\n' || c == EOF) break;
                ungetc(c, f);
                if (fscanf(f, "%ld %ld", &r, &k) != 2) break;
                if (bi >= obel.count || obel.m[bi].key != GBP_KEY(r, k)) fail("outgoing belief keys differ");
                bi++;
            }
            if (bi != obel.count) fail("outgoing belief count differs");
        } else {
            fail("unknown expectation line");
            return;
        }
    }
    if (vi != node.n_vars) fail("own variable count differs");
    if (fi != of2v.count) fail("outgoing f2v count differs");
    if (ei != ov2f.count) fail("outgoing v2f count differs");
}

#ifdef REPLAY_M4
int replay_main(int argc, char **argv);
int replay_main(int argc, char **argv) {
#else
int main(int argc, char **argv) {
#endif
    FILE *f;
    char op[8];
    if (argc < 2) {
        fprintf(stderr, "usage: replay_gbp SCRIPT [TOL]\n");
        return 2;
    }
    if (argc > 2) tol = strtod(argv[2], NULL);
    f = fopen(argv[1], "r");
    if (!f) {
        perror(argv[1]);
        return 2;
    }
    gbp_init(&node);
    while (fscanf(f, "%7s", op) == 1) {
        line_no++;
        if (op[0] == '#') { /* "# robot N": a new node */
            int c;
            while ((c = fgetc(f)) != '\n' && c != EOF) {
            }
            gbp_init(&node);
        } else if (strcmp(op, "V") == 0) {
            gbp_key k = rkey(f);
            gbp_real x[3];
            rv(f, x, 3);
            check_status(gbp_add_variable(&node, k, x));
        } else if (strcmp(op, "P") == 0) {
            gbp_fid fid = (gbp_fid)rl(f);
            gbp_key k = rkey(f);
            gbp_real z[3], info[9];
            rv(f, z, 3);
            rv(f, info, 9);
            check_status(gbp_add_prior(&node, fid, k, z, info, NULL));
        } else if (strcmp(op, "B") == 0) {
            gbp_fid fid = (gbp_fid)rl(f);
            gbp_key a = rkey(f), b = rkey(f);
            gbp_real z[3], info[9];
            rv(f, z, 3);
            rv(f, info, 9);
            check_status(gbp_add_between(&node, fid, a, b, z, info, NULL));
        } else if (strcmp(op, "R") == 0) {
            gbp_fid fid = (gbp_fid)rl(f);
            gbp_key a = rkey(f), b = rkey(f);
            gbp_real z[2], info[4], off[3], hk, guess[6] = {0, 0, 0, 0, 0, 0};
            long g;
            rv(f, z, 2);
            rv(f, info, 4);
            rv(f, off, 3);
            hk = (gbp_real)rd(f);
            g = rl(f);
            rv(f, guess + 3, 3);
            check_status(gbp_add_range_bearing(&node, fid, a, b, z, info, off, hk, g ? guess : NULL));
        } else if (strcmp(op, "X") == 0) {
            gbp_key keys[64];
            long cnt = rl(f), i;
            for (i = 0; i < cnt && i < 64; i++) keys[i] = rkey(f);
            gbp_remove_variables(&node, keys, (int)(cnt < 64 ? cnt : 64));
        } else if (strcmp(op, "RV") == 0 || strcmp(op, "RF") == 0) {
            gbp_fid fid = (gbp_fid)rl(f);
            gbp_key k = rkey(f);
            gbp_gauss g;
            rgauss(f, &g);
            check_status(op[1] == 'V' ? gbp_receive_v2f(&node, fid, k, &g) : gbp_receive_f2v(&node, fid, k, &g));
        } else if (strcmp(op, "RB") == 0) {
            gbp_key k = rkey(f);
            gbp_gauss g;
            rgauss(f, &g);
            gbp_receive_belief(&node, k, &g);
        } else if (strcmp(op, "S") == 0 || strcmp(op, "G") == 0) {
            gbp_key k = rkey(f);
            gbp_real x[3];
            rv(f, x, 3);
            check_status(op[0] == 'S' ? gbp_place_variable(&node, k, x) : gbp_set_remote_point(&node, k, x));
        } else if (strcmp(op, "C") == 0) {
            gbp_clear_factor_messages(&node);
        } else if (strcmp(op, "Z") == 0) {
            gbp_fid fid = (gbp_fid)rl(f);
            gbp_real z[3];
            rv(f, z, 3);
            check_status(gbp_set_prior_z(&node, fid, z));
        } else if (strcmp(op, "I") == 0) {
            int n = (int)rl(f);
            TIMER_T t0, t1;
            TIMER_NOW(t0);
            gbp_iterate(&node, n);
            TIMER_NOW(t1);
            iterate_s += TIMER_S(t0, t1);
            iterations += n;
            updates++;
            expect(f);
        } else {
            fail("unknown operation");
            break;
        }
    }
    fclose(f);
#ifdef REPLAY_M4
    printf("checks %ld failures %ld worst_mean_rel %.3g worst_lam_rel %.3g worst_belief_mahal %.3g iterate_calls %ld iterations %ld "
           "ticks_in_iterate %.0f\n",
           checks, failures, worst_mean, worst_lam, worst_mahal, updates, iterations, iterate_s);
#else
    printf("checks %ld failures %ld worst_mean_rel %.3g worst_lam_rel %.3g worst_belief_mahal %.3g iterate_calls %ld iterations %ld "
           "us_per_iteration %.3f\n",
           checks, failures, worst_mean, worst_lam, worst_mahal, updates, iterations,
           iterations ? 1e6 * iterate_s / (double)iterations : 0.0);
#endif
    return failures == 0 && checks > 0 ? 0 : 1;
}
