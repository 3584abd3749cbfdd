/* Links every gbp_core entry point into a minimal Cortex-M4 program (newlib-nano, no OS):
 * `make m4-size` prints its size next to the same program without the core (-DNO_GBP), so the
 * difference is the core's flash with the soft-float and libm routines it pulls in. */
#include <stddef.h>

#ifndef NO_GBP
#include "../core/gbp_core.h"

static gbp_node node;
static void sink(void *ctx, gbp_fid fid, gbp_key key, const gbp_gauss *m) {
    (void)ctx;
    (void)fid;
    (void)key;
    (void)m;
}
#endif

volatile int probe_input;

int main(void) {
#ifndef NO_GBP
    gbp_real x[9] = {0}, z[3] = {0}, g[6] = {0};
    gbp_gauss m = {{0}, {0}};
    gbp_key k = GBP_KEY(2, probe_input);
    gbp_init(&node);
    gbp_add_variable(&node, k, x);
    gbp_add_prior(&node, 1, k, z, x, NULL);
    gbp_add_between(&node, 2, k, k + 1, z, x, g);
    gbp_add_range_bearing(&node, 3, k, GBP_KEY(3, 0), z, x, z, 1, g);
    gbp_receive_v2f(&node, 3, GBP_KEY(3, 0), &m);
    gbp_receive_f2v(&node, 4, k, &m);
    gbp_receive_belief(&node, GBP_KEY(3, 0), &m);
    gbp_iterate(&node, 2);
    gbp_outgoing_f2v(&node, sink, NULL);
    gbp_outgoing_v2f(&node, sink, NULL);
    gbp_outgoing_beliefs(&node, sink, NULL);
    gbp_place_variable(&node, k, x);
    gbp_clear_factor_messages(&node);
    gbp_set_prior_z(&node, 1, z);
    gbp_set_remote_point(&node, GBP_KEY(3, 0), z);
    gbp_remove_variables(&node, &k, 1);
    return (int)node.n_vars;
#else
    return probe_input;
#endif
}
