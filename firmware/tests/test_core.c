/* Host unit tests of the portable firmware core. Exit status 0 only if every check passed.
 * Usage: test_core VECTOR_DIR   (reads python_v2.bin/.txt written by gen_python_vectors.py) */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/sweep.h"
#include "../core/swarm_v2.h"

static int failures = 0, checks = 0;
#define CHECK(cond)                                                          \
    do {                                                                     \
        checks++;                                                            \
        if (!(cond)) {                                                       \
            failures++;                                                      \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                    \
    } while (0)

static uint32_t lcg_state = 12345u;
static uint32_t lcg(void) {
    lcg_state = lcg_state * 1664525u + 1013904223u;
    return lcg_state >> 8;
}

static void test_crc(void) {
    const uint8_t check[] = "123456789";
    CHECK(sw_crc32(check, 9) == 0xCBF43926u); /* the catalogue check value of CRC-32/ISO-HDLC */
    CHECK(sw_crc32(check, 0) == 0x00000000u);
}

static void test_cobs_vectors(void) {
    uint8_t in[600], enc[620], dec[620];
    int k, n, i, r;
    /* vectors from Cheshire & Baker / the usual COBS examples */
    const uint8_t z1[] = {0x00};
    const uint8_t e1[] = {0x01, 0x01};
    const uint8_t z2[] = {0x11, 0x22, 0x00, 0x33};
    const uint8_t e2[] = {0x03, 0x11, 0x22, 0x02, 0x33};
    k = sw_cobs_encode(z1, 1, enc, sizeof enc);
    CHECK(k == 2 && memcmp(enc, e1, 2) == 0);
    k = sw_cobs_encode(z2, 4, enc, sizeof enc);
    CHECK(k == 5 && memcmp(enc, e2, 5) == 0);
    for (i = 0; i < 254; i++) in[i] = (uint8_t)(i + 1); /* 01..FE -> FF 01..FE */
    k = sw_cobs_encode(in, 254, enc, sizeof enc);
    CHECK(k == 255 && enc[0] == 0xFF && memcmp(enc + 1, in, 254) == 0);
    for (i = 0; i < 255; i++) in[i] = (uint8_t)(i + 1); /* 01..FF -> FF 01..FE 02 FF */
    k = sw_cobs_encode(in, 255, enc, sizeof enc);
    CHECK(k == 257 && enc[0] == 0xFF && enc[255] == 0x02 && enc[256] == 0xFF);
    /* round trips with many zeros and long non-zero runs */
    for (n = 0; n < 600; n++) {
        for (i = 0; i < n; i++) {
            uint32_t u = lcg() % 4u;
            in[i] = (uint8_t)(u == 0 ? 0 : (u == 1 ? 0xFF : 1 + lcg() % 255u));
        }
        k = sw_cobs_encode(in, (size_t)n, enc, sizeof enc);
        CHECK(k > 0 && k <= n + n / 254 + 1);
        for (i = 0; i < k; i++) CHECK(enc[i] != 0);
        r = sw_cobs_decode(enc, (size_t)k, dec, sizeof dec);
        CHECK(r == n && memcmp(dec, in, (size_t)n) == 0);
    }
    CHECK(sw_cobs_decode(enc, 0, dec, sizeof dec) == -1);
    enc[0] = 0x05; enc[1] = 0x01; /* code points past the end */
    CHECK(sw_cobs_decode(enc, 2, dec, sizeof dec) == -1);
    CHECK(sw_cobs_encode(in, 10, enc, 5) == -1); /* not enough space */
}

static void test_frames_and_resync(void) {
    uint8_t payload[SW_V2_MAX_PAYLOAD], wire[64][SW_V2_MAX_WIRE], stream[64 * SW_V2_MAX_WIRE + 512];
    int lens[64], corrupt[64], i, j, c, nframes, got, expect;
    size_t sn;
    sw_v2_rx_t rx;
    for (c = 0; c < 2000; c++) {
        nframes = 1 + (int)(lcg() % 12u);
        sn = 0;
        for (i = 0; i < nframes; i++) {
            size_t plen = lcg() % 60u;
            if (lcg() % 8u == 0) plen = SW_V2_MAX_PAYLOAD;
            for (j = 0; j < (int)plen; j++) payload[j] = (uint8_t)(lcg() % 3u == 0 ? 0 : lcg());
            lens[i] = sw_v2_encode(SW_V2_SCAN, (uint8_t)(2 + i), 0, (uint16_t)(c + i), lcg(), payload, plen, wire[i],
                                   sizeof wire[i]);
            CHECK(lens[i] > 0);
            corrupt[i] = (int)(lcg() % 4u == 0);
            if (lcg() % 3u == 0) { /* garbage between frames, terminated so it cannot merge */
                int g = (int)(lcg() % 20u);
                for (j = 0; j < g; j++) stream[sn++] = (uint8_t)(1 + lcg() % 255u);
                stream[sn++] = 0;
            }
            memcpy(stream + sn, wire[i], (size_t)lens[i]);
            if (corrupt[i]) { /* flip 1..3 bits, never in the delimiter */
                int flips = 1 + (int)(lcg() % 3u);
                for (j = 0; j < flips; j++) {
                    size_t at = sn + 1 + lcg() % (uint32_t)(lens[i] - 2);
                    stream[at] ^= (uint8_t)(1u << (lcg() % 8u));
                    if (stream[at] == 0) stream[at] = 0x5A; /* a flip to 0x00 would be a delimiter */
                    if (stream[at] == wire[i][at - sn]) stream[at] ^= 0x01;
                }
            }
            sn += (size_t)lens[i];
        }
        sw_v2_rx_init(&rx);
        got = 0;
        expect = 0;
        for (i = 0; i < nframes; i++) expect += !corrupt[i];
        j = 0;
        for (i = 0; i < (int)sn; i++) {
            if (sw_v2_rx_push(&rx, stream[i])) {
                /* every accepted frame is one of the uncorrupted ones, in order */
                while (j < nframes && corrupt[j]) j++;
                CHECK(j < nframes && rx.last.src == (uint8_t)(2 + j) && rx.last.seq == (uint16_t)(c + j));
                j++;
                got++;
            }
        }
        CHECK(got == expect);
    }
}

static void put_peak(float raw[SW_SWEEP_ROWS][SW_NUM_BINS], int direction, int f, float height) {
    int row = ((direction + 90) % 360) / 2, i;
    const float shape[5] = {0.4f, 0.8f, 1.0f, 0.8f, 0.4f};
    for (i = -2; i <= 2; i++) {
        int r = (row + i + 180) % 180;
        raw[r][f] += height * shape[i + 2];
        if (r == 0) raw[180][f] = raw[0][f];
    }
}

static void test_peaks(void) {
    static float raw[SW_SWEEP_ROWS][SW_NUM_BINS];
    sw_peak_t peaks[10];
    sw_peak_params_t p;
    int n, i, found280 = 0, found100 = 0;
    sw_peak_params_default(&p);
    /* the original merged 100 deg into 280 deg (signed separation -180 < 20); they are 180 apart */
    memset(raw, 0, sizeof raw);
    put_peak(raw, 280, 1, 0.5f);
    put_peak(raw, 100, 1, 0.3f);
    n = sw_find_peaks(&raw[0][0], &p, peaks, 10);
    CHECK(n == 2);
    for (i = 0; i < n; i++) {
        found280 |= peaks[i].direction == 280 && peaks[i].bin == 1;
        found100 |= peaks[i].direction == 100 && peaks[i].bin == 1;
    }
    CHECK(found280 && found100);
    /* a peak across the 270-degree row wrap is found once, with the right direction */
    memset(raw, 0, sizeof raw);
    put_peak(raw, 270, 0, 0.5f);
    n = sw_find_peaks(&raw[0][0], &p, peaks, 10);
    CHECK(n == 1 && peaks[0].direction == 270 && fabsf(peaks[0].magnitude - 0.5f * 3.4f) < 1e-5f);
    CHECK(peaks[0].quality == 255);
    /* two peaks 10 degrees apart in one bin merge into the stronger */
    memset(raw, 0, sizeof raw);
    put_peak(raw, 0, 2, 0.2f);
    put_peak(raw, 12, 2, 0.6f);
    n = sw_find_peaks(&raw[0][0], &p, peaks, 10);
    CHECK(n == 1 && peaks[0].direction == 12);
    /* 12 peaks, 10 slots: the 10 strongest survive (the original overwrote slot 9 with each later one) */
    memset(raw, 0, sizeof raw);
    for (i = 0; i < 12; i++) put_peak(raw, 30 * i, i % 5, 0.1f + 0.05f * (float)((i * 7) % 12));
    n = sw_find_peaks(&raw[0][0], &p, peaks, 10);
    CHECK(n == 10);
    for (i = 0; i < n; i++) CHECK(peaks[i].magnitude > (0.1f + 0.05f * 1.5f) * 3.4f); /* the two weakest (k=0,1) are gone */
    CHECK(sw_angle_separation(350, 10) == 20 && sw_angle_separation(10, 350) == 20 && sw_angle_separation(0, 180) == 180);
}

/* The robot's sweep bookkeeping (robot.ino sweepStep/finishSweep) over alternating half-sweeps, with one beacon at
 * 270 deg: its row (0, or 180 for the back sensor at pos 180) is sampled by one half-sweep direction only. Every
 * detection time must lie inside its own half-sweep; without sw_sweep_close the backward ones read the previous
 * sweep's row-0 time and wrapped to ~4294 s. */
static void test_sweep_times(void) {
    static float raw[SW_SWEEP_ROWS * SW_NUM_BINS];
    static uint32_t row_time_us[SW_SWEEP_ROWS];
    sw_peak_params_t prm;
    sw_peak_t peaks[10];
    uint32_t now = 5000000u, start = 0;
    int pos = 0, dir = 1, half, n, i, f;
    sw_peak_params_default(&prm);
    memset(raw, 0, sizeof raw);
    memset(row_time_us, 0, sizeof row_time_us);
    for (half = 0; half < 6; half++) {
        for (;;) {
            float front[SW_NUM_BINS], back[SW_NUM_BINS];
            /* the beacon at 270 deg, seen over +-4 deg: by the front sensor at pos 0..4 (rows 0..2) and by
               the back sensor at pos 176..180 (rows 178..180) */
            int d_front = pos, d_back = 180 - pos;
            if ((dir > 0 && pos == 0) || (dir < 0 && pos == 180)) start = now;
            for (f = 0; f < SW_NUM_BINS; f++) {
                front[f] = (f == 2 && d_front <= 4) ? 0.5f * (1.0f - 0.2f * (float)d_front) : 0.0f;
                back[f] = (f == 2 && d_back <= 4) ? 0.5f * (1.0f - 0.2f * (float)d_back) : 0.0f;
            }
            sw_sweep_store(raw, row_time_us, pos, now, front, back);
            now += 11605u;
            pos += 2 * dir;
            if (pos > 178 || pos < 2) {
                dir = -dir;
                break;
            }
        }
        sw_sweep_close(raw, row_time_us, dir < 0);
        n = sw_find_peaks(raw, &prm, peaks, 10);
        CHECK(n == 1 && peaks[0].direction == 270);
        for (i = 0; i < n; i++) {
            uint32_t dt = row_time_us[peaks[i].row] - start;
            CHECK(dt <= 90u * 11605u);
        }
    }
}

static void test_range(void) {
    /* Chassis 3 fit: m = 3160.9 d^-1.9322 -> calib (3160.9, 1/-1.9322) */
    float m = 3160.9f * powf(50.0f, -1.9322f);
    CHECK(fabsf(sw_magnitude_to_cm(m, 3160.9f, 1.0f / -1.9322f) - 50.0f) < 1e-3f);
    CHECK(sw_magnitude_to_cm(0.0f, 3160.9f, -0.5f) == 0.0f);
    CHECK(sw_magnitude_to_cm(2.0f, 1.0f, 1.0f) == 2.0f); /* the EEPROM default is the identity */
}

static int hexval(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    return -1;
}

/* Frames encoded by the Python host implementation decode here to exactly the listed fields. */
static void test_python_vectors(const char *dir) {
    char path[512], line[2048];
    static uint8_t data[1 << 16];
    FILE *fb, *ft;
    size_t n, i;
    sw_v2_rx_t rx;
    unsigned type, src, dst, seq, frames_expected = 0, crc_expected = 0, skipped_expected = 0;
    unsigned long t_us;
    int matched = 0, listed = 0;
    snprintf(path, sizeof path, "%s/python_v2.bin", dir);
    fb = fopen(path, "rb");
    snprintf(path, sizeof path, "%s/python_v2.txt", dir);
    ft = fopen(path, "r");
    CHECK(fb != NULL && ft != NULL);
    if (!fb || !ft) return;
    n = fread(data, 1, sizeof data, fb);
    fclose(fb);
    sw_v2_rx_init(&rx);
    i = 0;
    while (fgets(line, sizeof line, ft)) {
        char hex[1024];
        uint8_t payload[SW_V2_MAX_PAYLOAD];
        size_t plen = 0, k;
        if (sscanf(line, "# frames=%u crc_errors=%u bytes_skipped=%u", &frames_expected, &crc_expected,
                   &skipped_expected) == 3)
            continue;
        if (line[0] == '#') continue;
        hex[0] = 0;
        if (sscanf(line, "%u %u %u %u %lu %1023s", &type, &src, &dst, &seq, &t_us, hex) < 5) continue;
        if (strcmp(hex, "-") == 0) hex[0] = 0;
        for (k = 0; hex[2 * k] && hex[2 * k + 1]; k++)
            payload[plen++] = (uint8_t)(hexval(hex[2 * k]) * 16 + hexval(hex[2 * k + 1]));
        listed++;
        /* advance the receiver to its next frame */
        while (i < n) {
            if (sw_v2_rx_push(&rx, data[i++])) break;
        }
        CHECK(rx.last.type == type && rx.last.src == src && rx.last.dst == dst && rx.last.seq == seq &&
              rx.last.t_us == (uint32_t)t_us && rx.last.payload_len == plen &&
              memcmp(rx.last.payload, payload, plen) == 0);
        matched++;
    }
    while (i < n) sw_v2_rx_push(&rx, data[i++]);
    fclose(ft);
    CHECK(listed > 5 && matched == listed);
    CHECK(rx.frames == frames_expected && rx.crc_errors == crc_expected && rx.bytes_skipped == skipped_expected);
}

int main(int argc, char **argv) {
    test_crc();
    test_cobs_vectors();
    test_frames_and_resync();
    test_peaks();
    test_sweep_times();
    test_range();
    test_python_vectors(argc > 1 ? argv[1] : "vectors");
    printf("firmware core: %d checks, %d failed\n", checks, failures);
    return failures ? 1 : 0;
}
