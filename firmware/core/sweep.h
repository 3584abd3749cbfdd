/*
 * Sweep peak detection and magnitude -> range, fixing the 2018 firmware's parseScan bugs:
 *  - merging used a signed separation (a wrap from 270..358 into 0..268 always merged);
 *    here the separation is the true circular distance min(|a-b|, 360-|a-b|);
 *  - when the list was full every later peak overwrote slot 9; here a new peak replaces the
 *    weakest one only if it is stronger, so the list holds the strongest peaks;
 *  - empty slots kept stale direction/bin; here the count is explicit and the rest is zeroed.
 * Also reports a per-peak quality and the row (so the caller can attach the sample time).
 */
#ifndef SWARM_SWEEP_H
#define SWARM_SWEEP_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define SW_SWEEP_ROWS 181 /* row k covers direction 2k-90 (wrapped); rows 0 and 180 are both 270 deg */
#define SW_NUM_BINS 5

typedef struct {
    float floor;            /* DETECTOR_FLOOR, 0.03 */
    int min_separation_deg; /* MIN_PEAK_SEPARATION, 20 */
} sw_peak_params_t;

typedef struct {
    float magnitude;    /* sum of the 5 window samples (the firmware's peak strength) */
    int16_t direction;  /* clockwise degrees 0..358 */
    int16_t bin;        /* frequency index 0..4 */
    uint8_t quality;    /* 0..255: (peak - highest sample 3 rows away) / peak */
    uint8_t row;        /* RawData row of the peak centre, 0..179 */
} sw_peak_t;

void sw_peak_params_default(sw_peak_params_t *p);

/* Peaks of one sweep's RawData; writes up to max_out peaks (the strongest) and returns the count. */
/* raw is RawData flattened row-major: raw[row * SW_NUM_BINS + bin], SW_SWEEP_ROWS rows. */
int sw_find_peaks(const float *raw, const sw_peak_params_t *p, sw_peak_t *out, int max_out);

/* One servo position of a half-sweep: the front sensor's bin magnitudes go to row pos/2, the back sensor's to row
 * (pos+180)/2, both stamped with now_us. pos is the servo position in degrees, even, 0..180. */
void sw_sweep_store(float *raw, uint32_t *row_time_us, int pos, uint32_t now_us, const float *front, const float *back);

/* End of a half-sweep, before sw_find_peaks. The 270-degree direction has two rows, 0 and 180, and a half-sweep
 * samples only one: forward (pos 0 up to 178) row 0, backward (180 down to 2) row 180. The other still holds the
 * previous half-sweep; this copies the fresh row over it, magnitudes and time, so that the peaks and the detection
 * times (row_time_us[peak.row] - sweep start) are of this half-sweep only. */
void sw_sweep_close(float *raw, uint32_t *row_time_us, int forward);

/* magToCm: pow(m / calib1, calib2) for m > 0 (calib1 = A, calib2 = 1/B of m = A d_cm^B), else 0. */
float sw_magnitude_to_cm(float magnitude, float calib1, float calib2);

/* Circular distance between two directions in degrees, 0..180. */
int sw_angle_separation(int a_deg, int b_deg);

#ifdef __cplusplus
}
#endif
#endif
