/* swarm_fg protocol v2 — portable core. See swarm_v2.h and PROTOCOL.md. */
#include "swarm_v2.h"

#include <string.h>

/* 16-entry (nibble) table of the reflected polynomial 0xEDB88320: 64 bytes of flash. */
static const uint32_t crc_nibble[16] = {
    0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u, 0x4DB26158u, 0x5005713Cu,
    0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu, 0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu};

uint32_t sw_crc32_update(uint32_t c, const uint8_t *data, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) {
        c ^= data[i];
        c = (c >> 4) ^ crc_nibble[c & 0x0Fu];
        c = (c >> 4) ^ crc_nibble[c & 0x0Fu];
    }
    return c;
}

uint32_t sw_crc32(const uint8_t *data, size_t n) { return sw_crc32_update(0xFFFFFFFFu, data, n) ^ 0xFFFFFFFFu; }

int sw_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap) {
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    if (cap < 1) return -1;
    for (i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code = 1;
            code_at = o++;
            if (o > cap) return -1;
        } else {
            if (o >= cap) return -1;
            out[o++] = in[i];
            code++;
            if (code == 0xFF) {
                out[code_at] = code;
                code = 1;
                if (i + 1 == n) return (int)o; /* a final full block needs no successor */
                code_at = o++;
                if (o > cap) return -1;
            }
        }
    }
    out[code_at] = code;
    return (int)o;
}

int sw_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap) {
    size_t i = 0, o = 0, j;
    if (n == 0) return -1;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n) return -1;
        for (j = 1; j < code; j++) {
            if (in[i + j] == 0 || o >= cap) return -1;
            out[o++] = in[i + j];
        }
        i += code;
        if (code != 0xFF && i < n) {
            if (o >= cap) return -1;
            out[o++] = 0;
        }
    }
    return (int)o;
}

void sw_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
void sw_put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}
void sw_put_f32(uint8_t *p, float v) {
    uint32_t u;
    memcpy(&u, &v, 4);
    sw_put_u32(p, u);
}
uint16_t sw_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
uint32_t sw_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
float sw_get_f32(const uint8_t *p) {
    uint32_t u = sw_get_u32(p);
    float v;
    memcpy(&v, &u, 4);
    return v;
}

int sw_v2_encode(uint8_t type, uint8_t src, uint8_t dst, uint16_t seq, uint32_t t_us, const uint8_t *payload,
                 size_t payload_len, uint8_t *out, size_t cap) {
    uint8_t raw[SW_V2_MAX_FRAME];
    size_t n = SW_V2_HEADER_SIZE + payload_len;
    int k;
    if (payload_len > SW_V2_MAX_PAYLOAD) return SW_V2_ERR_LENGTH;
    raw[0] = SW_V2_VERSION;
    raw[1] = type;
    raw[2] = src;
    raw[3] = dst;
    sw_put_u16(raw + 4, seq);
    sw_put_u32(raw + 6, t_us);
    if (payload_len) memcpy(raw + SW_V2_HEADER_SIZE, payload, payload_len);
    sw_put_u32(raw + n, sw_crc32(raw, n));
    n += SW_V2_CRC_SIZE;
    if (cap < 2) return SW_V2_ERR_SPACE;
    out[0] = 0; /* leading delimiter: flushes whatever garbage preceded the frame */
    k = sw_cobs_encode(raw, n, out + 1, cap - 2);
    if (k < 0) return SW_V2_ERR_SPACE;
    out[k + 1] = 0;
    return k + 2;
}

int sw_v2_parse(const uint8_t *raw, size_t n, sw_v2_frame_t *f) {
    if (n < SW_V2_HEADER_SIZE + SW_V2_CRC_SIZE || n > SW_V2_MAX_FRAME) return SW_V2_ERR_LENGTH;
    if (sw_crc32(raw, n - SW_V2_CRC_SIZE) != sw_get_u32(raw + n - SW_V2_CRC_SIZE)) return SW_V2_ERR_CRC;
    if (raw[0] != SW_V2_VERSION) return SW_V2_ERR_VERSION;
    f->version = raw[0];
    f->type = raw[1];
    f->src = raw[2];
    f->dst = raw[3];
    f->seq = sw_get_u16(raw + 4);
    f->t_us = sw_get_u32(raw + 6);
    f->payload = raw + SW_V2_HEADER_SIZE;
    f->payload_len = (uint16_t)(n - SW_V2_HEADER_SIZE - SW_V2_CRC_SIZE);
    return SW_V2_OK;
}

void sw_v2_rx_init(sw_v2_rx_t *rx) {
    memset(rx, 0, sizeof(*rx));
    rx->in_sync = 1;
}

static void rx_bad(sw_v2_rx_t *rx, size_t nbytes) {
    rx->bytes_skipped += (uint32_t)nbytes;
    if (rx->in_sync) {
        rx->in_sync = 0;
        rx->resyncs++;
    }
}

int sw_v2_rx_push(sw_v2_rx_t *rx, uint8_t byte) {
    int k, err;
    if (byte != 0) {
        if (rx->discarding) {
            rx->bytes_skipped++;
            return 0;
        }
        if (rx->n >= sizeof(rx->buf)) { /* longer than any valid frame */
            rx_bad(rx, rx->n + 1);
            rx->n = 0;
            rx->discarding = 1;
            rx->length_errors++;
            return 0;
        }
        rx->buf[rx->n++] = byte;
        return 0;
    }
    if (rx->discarding) {
        rx->discarding = 0;
        rx->bytes_skipped++;
        return 0;
    }
    if (rx->n == 0) return 0; /* back-to-back delimiters */
    k = sw_cobs_decode(rx->buf, rx->n, rx->frame, sizeof(rx->frame));
    if (k < 0) {
        rx->cobs_errors++;
        rx_bad(rx, rx->n + 1);
        rx->n = 0;
        return 0;
    }
    err = sw_v2_parse(rx->frame, (size_t)k, &rx->last);
    if (err != SW_V2_OK) {
        if (err == SW_V2_ERR_CRC) rx->crc_errors++;
        else if (err == SW_V2_ERR_VERSION) rx->version_errors++;
        else rx->length_errors++;
        rx_bad(rx, rx->n + 1);
        rx->n = 0;
        return 0;
    }
    rx->n = 0;
    rx->in_sync = 1;
    rx->frames++;
    return 1;
}

size_t sw_v2_pack_scan(uint8_t *out, uint16_t sweep_id, uint32_t sweep_start_us, int flags,
                       const sw_v2_detection_t *dets, size_t n) {
    size_t i, o;
    if (n > SW_V2_MAX_DETECTIONS) n = SW_V2_MAX_DETECTIONS;
    sw_put_u16(out, sweep_id);
    sw_put_u32(out + 2, sweep_start_us);
    out[6] = (uint8_t)(flags & 3); /* bit 0 forward sweep, bit 1 more fragments follow */
    out[7] = (uint8_t)n;
    o = SW_V2_SCAN_HEAD_SIZE;
    for (i = 0; i < n; i++) {
        sw_put_u32(out + o, dets[i].dt_us);
        sw_put_u16(out + o + 4, dets[i].range_mm);
        sw_put_u16(out + o + 6, dets[i].direction_cdeg);
        out[o + 8] = dets[i].bin;
        out[o + 9] = dets[i].quality;
        sw_put_f32(out + o + 10, dets[i].magnitude);
        o += SW_V2_DETECTION_SIZE;
    }
    return o;
}

int sw_v2_unpack_scan(const uint8_t *p, size_t n, uint16_t *sweep_id, uint32_t *sweep_start_us, int *flags,
                      sw_v2_detection_t *dets) {
    size_t i, count, o;
    if (n < SW_V2_SCAN_HEAD_SIZE) return -1;
    count = p[7];
    if (count > SW_V2_MAX_DETECTIONS || n != SW_V2_SCAN_HEAD_SIZE + count * SW_V2_DETECTION_SIZE) return -1;
    *sweep_id = sw_get_u16(p);
    *sweep_start_us = sw_get_u32(p + 2);
    *flags = p[6] & 3;
    o = SW_V2_SCAN_HEAD_SIZE;
    for (i = 0; i < count; i++) {
        dets[i].dt_us = sw_get_u32(p + o);
        dets[i].range_mm = sw_get_u16(p + o + 4);
        dets[i].direction_cdeg = sw_get_u16(p + o + 6);
        dets[i].bin = p[o + 8];
        dets[i].quality = p[o + 9];
        dets[i].magnitude = sw_get_f32(p + o + 10);
        o += SW_V2_DETECTION_SIZE;
    }
    return (int)count;
}

size_t sw_v2_pack_odometry(uint8_t *out, int32_t steps_right, int32_t steps_left, int32_t rate_right_usps,
                           int32_t rate_left_usps) {
    sw_put_u32(out, (uint32_t)steps_right);
    sw_put_u32(out + 4, (uint32_t)steps_left);
    sw_put_u32(out + 8, (uint32_t)rate_right_usps);
    sw_put_u32(out + 12, (uint32_t)rate_left_usps);
    return 16;
}

size_t sw_v2_pack_heartbeat(uint8_t *out, uint16_t fw_version, int auto_mode, int verbose, uint16_t battery_mv) {
    sw_put_u16(out, fw_version);
    out[2] = auto_mode ? 1u : 0u;
    out[3] = verbose ? 1u : 0u;
    sw_put_u16(out + 4, battery_mv);
    return 6;
}

size_t sw_v2_pack_ack(uint8_t *out, uint16_t acked_seq, uint8_t cmd, uint8_t status) {
    sw_put_u16(out, acked_seq);
    out[2] = cmd;
    out[3] = status;
    return 4;
}
