/* One gbp_node in .bss: `make cross` reports its size as the core's RAM at the GBP_MAX_* limits. */
#include "../core/gbp_core.h"

gbp_node gbp_the_node;
