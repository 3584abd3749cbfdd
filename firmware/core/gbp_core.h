/* One robot's share of the swarm's factor graph: Gaussian belief propagation (Robot Web), the
 * C counterpart of swarm_fg/decentral/gbp.py (GBPNode) and factors.py, with fixed memory.
 *
 * Poses are (x_m, y_m, theta_rad) in the swarm's world frame (x forward, y left, theta CCW).
 * A Gaussian message is exp(-1/2 (x - mean)^T lam (x - mean)), lam 3x3 row-major, positive
 * semi-definite and possibly singular. The node owns some pose variables (its keyframes) and
 * factors (prior, odometry between, range-bearing detection); a factor may touch a variable
 * another robot owns, whose messages come and go by radio (firmware/PROTOCOL.md section 4).
 *
 * No heap: every table is a static-size array in gbp_node, sized by the GBP_MAX_* limits
 * below (override with -D). A call that would exceed a limit returns GBP_E_FULL_* and leaves
 * the node unchanged. Tables keep insertion order, as the Python dicts do, so sums run in the
 * same order. gbp_real is the arithmetic type: double by default (the Python semantics up to
 * rounding); -DGBP_SINGLE gives a float build for the Cortex-M4F's single-precision FPU, which
 * agrees with Python far less closely (see firmware/README.md). */
#ifndef GBP_CORE_H
#define GBP_CORE_H

#include <stdint.h>

#ifdef GBP_SINGLE
#define GBP_REAL float
#else
#define GBP_REAL double
#endif
typedef GBP_REAL gbp_real;

#ifndef GBP_MAX_VARS
#define GBP_MAX_VARS 16 /* own keyframes in the window (12 s at 1 s keyframes: 13) */
#endif
/* The densest neighbourhood of a 20-robot simulated flock (60 s, seed 1; robots 2, 7, 12, 17) had
 * 13 own keyframes, 115 factors, 101 remote poses, 40 received v2f and 62 received f2v messages. */
#ifndef GBP_MAX_FACTORS
#define GBP_MAX_FACTORS 128 /* own factors: priors, odometry, detections */
#endif
#ifndef GBP_MAX_REMOTE_VARS
#define GBP_MAX_REMOTE_VARS 112 /* neighbours' poses that own factors touch */
#endif
#ifndef GBP_MAX_REMOTE_MSGS
#define GBP_MAX_REMOTE_MSGS 72 /* each of: received v2f (to own factors), received f2v (to own poses) */
#endif

/* Status codes (0 = success). */
#define GBP_OK 0
#define GBP_E_FULL_VARS (-1)
#define GBP_E_FULL_FACTORS (-2)
#define GBP_E_FULL_REMOTE_VARS (-3)
#define GBP_E_FULL_REMOTE_MSGS (-4)
#define GBP_E_NO_GUESS (-5)   /* a remote variable of a new factor has no first guess */
#define GBP_E_NOT_FOUND (-6)  /* the key or factor id is not in the node */

/* A pose variable: robot id and keyframe index. */
typedef uint32_t gbp_key;
#define GBP_KEY(robot, keyframe) ((gbp_key)(((uint32_t)(robot) << 24) | ((uint32_t)(keyframe) & 0xFFFFFFu)))
#define GBP_KEY_ROBOT(k) ((unsigned)((k) >> 24))
#define GBP_KEY_FRAME(k) ((unsigned)((k) & 0xFFFFFFu))

/* A factor id, chosen by the caller (unique among the factors it owns and receives f2v for). */
typedef uint64_t gbp_fid;

enum { GBP_PRIOR = 0, GBP_BETWEEN = 1, GBP_RANGE_BEARING = 2 };

typedef struct {
    gbp_real mean[3]; /* m, m, rad */
    gbp_real lam[9];  /* information, row-major 3x3 (m^-2, m^-1 rad^-1, rad^-2) */
} gbp_gauss;

/* How the node stores a message: the information's upper triangle (xx, xy, xt, yy, yt, tt), and
 * the heading the mean's heading is unwrapped next to (rad; a factor's message: its
 * linearization point's; a belief or a received message: the mean's own). A barely determined
 * message's mean can lie many turns away: only at - ref is wrapped when it is re-expressed about
 * a point ref (gaussian.py heading_offset). */
typedef struct {
    gbp_real mean[3];
    gbp_real at;
    gbp_real lam6[6];
} gbp_packed;

typedef struct {
    gbp_fid fid;
    uint8_t type;       /* GBP_PRIOR, GBP_BETWEEN, GBP_RANGE_BEARING */
    uint8_t nkeys;      /* 1 (prior) or 2 */
    uint8_t has_f2v[2]; /* whether f2v[t] holds this factor's last message to keys[t] */
    gbp_key keys[2];
    gbp_real z[3];      /* prior: pose; between: (dx, dy, dtheta) in keys[0]'s frame; range-bearing: (range m, bearing rad) */
    gbp_real info6[6];  /* noise information, upper triangle as gbp_packed (range-bearing: the 2x2 in [0], [1], [3]) */
    gbp_real offset[3]; /* range-bearing: sensor pose in keys[0]'s frame */
    gbp_real huber_k;   /* range-bearing: Huber threshold, Mahalanobis units; < 0: none */
    gbp_packed f2v[2];
} gbp_factor;

typedef struct {
    gbp_key key;
    gbp_real x0[3]; /* linearization point */
    gbp_packed belief;
} gbp_var;

typedef struct {
    gbp_key key;
    uint8_t heard; /* a belief of it has been received */
    gbp_real x0[3];
} gbp_remote_var;

typedef struct { /* a remote variable's last message to an own factor */
    gbp_fid fid;
    gbp_key key;
    gbp_packed msg;
} gbp_v2f_in;

typedef struct { /* a remote factor's last message to an own variable */
    gbp_fid fid;
    gbp_key key;
    uint8_t absorbed; /* the current beliefs were made from absorbed_msg */
    gbp_packed msg;
    gbp_packed absorbed_msg;
} gbp_f2v_in;

typedef struct {
    gbp_real max_step_m;   /* trust region per iteration, m */
    gbp_real max_step_rad; /* trust region per iteration, rad */
    uint16_t n_vars, n_factors, n_remote, n_v2f, n_f2v;
    gbp_var vars[GBP_MAX_VARS];
    gbp_factor factors[GBP_MAX_FACTORS];
    gbp_remote_var remote[GBP_MAX_REMOTE_VARS];
    gbp_v2f_in v2f_in[GBP_MAX_REMOTE_MSGS];
    gbp_f2v_in f2v_in[GBP_MAX_REMOTE_MSGS];
} gbp_node;

/* Called once per outgoing message (fid is 0 for beliefs). */
typedef void (*gbp_emit_fn)(void *ctx, gbp_fid fid, gbp_key key, const gbp_gauss *msg);

/* An empty node with the Python defaults' trust region (0.25 m, 0.5 rad). */
void gbp_init(gbp_node *n);

/* Own a new pose variable with linearization point x0 (3,); belief (x0, 1e-6 I). An existing
 * key is reset in place. */
int gbp_add_variable(gbp_node *n, gbp_key key, const gbp_real x0[3]);

/* Own a factor. guess: NULL or nkeys x 3 first linearization points, used for the remote keys
 * not yet known (a remote key without either is GBP_E_NO_GUESS). An existing fid is replaced
 * in place. info: prior/between 3x3, range-bearing 2x2 (row-major). huber_k < 0: no kernel. */
int gbp_add_prior(gbp_node *n, gbp_fid fid, gbp_key key, const gbp_real z[3], const gbp_real info[9],
                  const gbp_real *guess);
int gbp_add_between(gbp_node *n, gbp_fid fid, gbp_key a, gbp_key b, const gbp_real z[3], const gbp_real info[9],
                    const gbp_real *guess);
int gbp_add_range_bearing(gbp_node *n, gbp_fid fid, gbp_key observer, gbp_key target, const gbp_real z[2],
                          const gbp_real info[4], const gbp_real offset[3], gbp_real huber_k, const gbp_real *guess);

/* Forget own variables keys[0..count) and every factor and message touching them; remote
 * variables no factor uses any more are dropped. */
void gbp_remove_variables(gbp_node *n, const gbp_key *keys, int count);

/* Radio side, as GBPNode.receive_v2f / receive_belief / receive_f2v (messages the node cannot
 * use are ignored: GBP_OK). A full table of received messages drops the held message of the
 * oldest keyframe for a new one, or does not keep a new one older than all it holds. */
int gbp_receive_v2f(gbp_node *n, gbp_fid fid, gbp_key key, const gbp_gauss *msg);
void gbp_receive_belief(gbp_node *n, gbp_key key, const gbp_gauss *belief);
int gbp_receive_f2v(gbp_node *n, gbp_fid fid, gbp_key key, const gbp_gauss *msg);

/* `iterations` synchronous GBP iterations: every own factor's messages, then every own
 * variable's belief and trust-region step. */
void gbp_iterate(gbp_node *n, int iterations);

/* Outgoing messages of the current state, in table order: own factors' messages to remote
 * variables; own variables' messages to the remote factors that wrote to them (belief /
 * absorbed f2v); beliefs of those variables (ascending key, fid 0). */
void gbp_outgoing_f2v(const gbp_node *n, gbp_emit_fn emit, void *ctx);
void gbp_outgoing_v2f(const gbp_node *n, gbp_emit_fn emit, void *ctx);
void gbp_outgoing_beliefs(const gbp_node *n, gbp_emit_fn emit, void *ctx);

/* Placement into the shared frame (RobotEstimator._rebase): set an own variable's point and
 * belief (x, 1e-6 I); forget every own factor's last messages; set a prior's z; set a remote
 * variable's linearization point. */
int gbp_place_variable(gbp_node *n, gbp_key key, const gbp_real x[3]);
void gbp_clear_factor_messages(gbp_node *n);
int gbp_set_prior_z(gbp_node *n, gbp_fid fid, const gbp_real z[3]);
int gbp_set_remote_point(gbp_node *n, gbp_key key, const gbp_real x[3]);

/* Own variable with that key, or NULL. */
const gbp_var *gbp_find_var(const gbp_node *n, gbp_key key);

/* A stored message as mean and full 3x3 information. */
void gbp_unpack(const gbp_packed *p, gbp_gauss *out);

/* Own variable's belief (and linearization point x0, if not NULL); GBP_E_NOT_FOUND if not own. */
int gbp_get_belief(const gbp_node *n, gbp_key key, gbp_gauss *belief, gbp_real x0[3]);

/* belief / msg (a belief without one incoming message), as gaussian.subtract. */
void gbp_subtract(const gbp_gauss *belief, const gbp_gauss *msg, gbp_gauss *out);

#endif
