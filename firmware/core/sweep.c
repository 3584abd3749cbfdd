/* Sweep peak detection (fixed parseScan) and magnitude -> range. See sweep.h. */
#include "sweep.h"

#include <math.h>
#include <string.h>

#define SW_ROWS_CIRC 180 /* rows 0..179 are one full turn */

void sw_peak_params_default(sw_peak_params_t *p) {
    p->floor = 0.03f;
    p->min_separation_deg = 20;
}

int sw_angle_separation(int a_deg, int b_deg) {
    int d = (a_deg - b_deg) % 360;
    if (d < 0) d += 360;
    return d > 180 ? 360 - d : d;
}

/* value of a row on the circle; direction 270 has two rows (0 and 180): take the larger */
static float row_value(const float *raw, int row, int f) {
    row %= SW_ROWS_CIRC;
    if (row < 0) row += SW_ROWS_CIRC;
    if (row == 0) {
        float a = raw[f], b = raw[180 * SW_NUM_BINS + f];
        return a > b ? a : b;
    }
    return raw[row * SW_NUM_BINS + f];
}

int sw_find_peaks(const float *raw, const sw_peak_params_t *p, sw_peak_t *out, int max_out) {
    int count = 0, f, b, i, k;
    if (max_out <= 0) return 0;
    memset(out, 0, sizeof(*out) * (size_t)max_out);
    for (f = 0; f < SW_NUM_BINS; f++) {
        for (b = 0; b < SW_ROWS_CIRC; b++) {
            float v = row_value(raw, b, f), sum = 0.0f, last = 0.0f, edge, q;
            int ok = 1, angle, merged = 0;
            if (!(v > p->floor)) continue;
            for (i = -2; i <= 2 && ok; i++) {
                float n = row_value(raw, b + i, f);
                if (n > v) ok = 0;
                else if (i < 0 && n + p->floor < last) ok = 0;
                else if (i > 0 && n - p->floor > last) ok = 0;
                sum += n;
                last = n;
            }
            if (!ok) continue;
            angle = (2 * b - 90 + 360) % 360;
            edge = row_value(raw, b - 3, f);
            if (row_value(raw, b + 3, f) > edge) edge = row_value(raw, b + 3, f);
            q = (v - edge) / v;
            if (q < 0.0f) q = 0.0f;
            if (q > 1.0f) q = 1.0f;
            for (k = 0; k < count; k++) {
                if (out[k].bin != f || sw_angle_separation(angle, out[k].direction) >= p->min_separation_deg) continue;
                merged = 1;
                if (sum > out[k].magnitude) {
                    out[k].magnitude = sum;
                    out[k].direction = (int16_t)angle;
                    out[k].quality = (uint8_t)(q * 255.0f + 0.5f);
                    out[k].row = (uint8_t)b;
                }
                break;
            }
            if (merged) continue;
            k = count;
            if (count == max_out) { /* full: replace the weakest if this one is stronger */
                int w = 0;
                for (i = 1; i < count; i++)
                    if (out[i].magnitude < out[w].magnitude) w = i;
                if (!(sum > out[w].magnitude)) continue;
                k = w;
            } else {
                count++;
            }
            out[k].magnitude = sum;
            out[k].direction = (int16_t)angle;
            out[k].bin = (int16_t)f;
            out[k].quality = (uint8_t)(q * 255.0f + 0.5f);
            out[k].row = (uint8_t)b;
        }
    }
    return count;
}

void sw_sweep_store(float *raw, uint32_t *row_time_us, int pos, uint32_t now_us, const float *front, const float *back) {
    int f, row_front = pos / 2, row_back = (pos + 180) / 2;
    for (f = 0; f < SW_NUM_BINS; f++) {
        raw[row_front * SW_NUM_BINS + f] = front[f];
        raw[row_back * SW_NUM_BINS + f] = back[f];
    }
    row_time_us[row_front] = now_us;
    row_time_us[row_back] = now_us;
}

void sw_sweep_close(float *raw, uint32_t *row_time_us, int forward) {
    int fresh = forward ? 0 : 180, stale = forward ? 180 : 0;
    memcpy(raw + stale * SW_NUM_BINS, raw + fresh * SW_NUM_BINS, sizeof(float) * SW_NUM_BINS);
    row_time_us[stale] = row_time_us[fresh];
}

float sw_magnitude_to_cm(float magnitude, float calib1, float calib2) {
    if (!(magnitude > 0.0f) || calib1 == 0.0f) return 0.0f;
    return powf(magnitude / calib1, calib2);
}
