/*
 * swarm_fg protocol v2 — portable core (frame encode/decode, COBS, CRC-32).
 * Plain C99, no allocation, no globals; builds on the host (gcc) and on the Teensy 3.2
 * (arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb). The wire format is specified in
 * firmware/PROTOCOL.md; swarm_fg/protocol/v2.py is the host implementation.
 */
#ifndef SWARM_V2_H
#define SWARM_V2_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define SW_V2_VERSION 2u
#define SW_V2_HEADER_SIZE 10u
#define SW_V2_CRC_SIZE 4u
#define SW_V2_MAX_FRAME 256u
#define SW_V2_MAX_PAYLOAD (SW_V2_MAX_FRAME - SW_V2_HEADER_SIZE - SW_V2_CRC_SIZE)
/* COBS adds one byte per started 254-byte block; plus the 0x00 delimiter */
#define SW_V2_MAX_ENCODED (SW_V2_MAX_FRAME + SW_V2_MAX_FRAME / 254u + 1u)
#define SW_V2_MAX_WIRE (SW_V2_MAX_ENCODED + 2u) /* 0x00 COBS(frame) 0x00 */
#define SW_V2_MAX_DETECTIONS 16u

#define SW_V2_HOST_ID 0u
#define SW_V2_GATEWAY_ID 1u

enum sw_v2_type {
    SW_V2_HEARTBEAT = 0x01,
    SW_V2_CONFIG = 0x02,
    SW_V2_SCAN = 0x10,
    SW_V2_ODOMETRY = 0x11,
    SW_V2_COMMAND = 0x20,
    SW_V2_ACK = 0x21
};

enum sw_v2_ack_status { SW_V2_ACK_OK = 0, SW_V2_ACK_BAD_ARGS = 1, SW_V2_ACK_UNSUPPORTED = 2 };

/* legacy command codes, reused inside v2 COMMAND frames */
enum sw_cmd {
    SW_CMD_DUMP = 0x10,
    SW_CMD_SET_ID = 0x11,
    SW_CMD_VERBOSE = 0x12,
    SW_CMD_SET_CONSTS = 0x13,
    SW_CMD_SET_CONST = 0x14,
    SW_CMD_STOP = 0x15,
    SW_CMD_DRIVE = 0x16,
    SW_CMD_SET_CHANNEL = 0x17,
    SW_CMD_AUTO = 0x18
};

enum sw_v2_error {
    SW_V2_OK = 0,
    SW_V2_ERR_LENGTH = -1,
    SW_V2_ERR_CRC = -2,
    SW_V2_ERR_VERSION = -3,
    SW_V2_ERR_COBS = -4,
    SW_V2_ERR_SPACE = -5
};

typedef struct {
    uint8_t version;
    uint8_t type;
    uint8_t src;
    uint8_t dst;
    uint16_t seq;
    uint32_t t_us;
    const uint8_t *payload; /* points into the caller's / receiver's buffer */
    uint16_t payload_len;
} sw_v2_frame_t;

/* CRC-32/ISO-HDLC (zlib): poly 0x04C11DB7 reflected, init/xorout 0xFFFFFFFF. */
uint32_t sw_crc32(const uint8_t *data, size_t n);
uint32_t sw_crc32_update(uint32_t state, const uint8_t *data, size_t n); /* state starts at 0xFFFFFFFF */

/* COBS; both return the output length, or -1 (bad input / not enough space). */
int sw_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);
int sw_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

/* Wire bytes 0x00 COBS(header|payload|crc) 0x00 into out; returns their count or SW_V2_ERR_*. */
int sw_v2_encode(uint8_t type, uint8_t src, uint8_t dst, uint16_t seq, uint32_t t_us,
                 const uint8_t *payload, size_t payload_len, uint8_t *out, size_t cap);

/* Check an unstuffed frame (length, CRC, version) and fill f; SW_V2_OK or SW_V2_ERR_*. */
int sw_v2_parse(const uint8_t *raw, size_t n, sw_v2_frame_t *f);

/* Byte-at-a-time receiver with resync (never fails on bad input; counts what it drops). */
typedef struct {
    uint8_t buf[SW_V2_MAX_ENCODED];
    size_t n;
    int discarding; /* in an over-long run: drop up to the next delimiter */
    int in_sync;
    uint8_t frame[SW_V2_MAX_FRAME];
    sw_v2_frame_t last; /* valid after sw_v2_rx_push returned 1, until the next push */
    uint32_t frames, crc_errors, cobs_errors, length_errors, version_errors, bytes_skipped, resyncs;
} sw_v2_rx_t;

void sw_v2_rx_init(sw_v2_rx_t *rx);
int sw_v2_rx_push(sw_v2_rx_t *rx, uint8_t byte); /* 1 when rx->last holds a new valid frame */

/* little-endian field helpers */
void sw_put_u16(uint8_t *p, uint16_t v);
void sw_put_u32(uint8_t *p, uint32_t v);
void sw_put_f32(uint8_t *p, float v);
uint16_t sw_get_u16(const uint8_t *p);
uint32_t sw_get_u32(const uint8_t *p);
float sw_get_f32(const uint8_t *p);

/* Payloads (layouts in PROTOCOL.md). Each returns the payload length written. */
typedef struct {
    uint32_t dt_us;
    uint16_t range_mm;
    uint16_t direction_cdeg;
    uint8_t bin;
    uint8_t quality;
    float magnitude;
} sw_v2_detection_t;

#define SW_V2_SCAN_HEAD_SIZE 8u
#define SW_V2_DETECTION_SIZE 14u
/* flags: bit 0 = forward sweep, bit 1 = more SCAN fragments of this sweep follow */
#define SW_V2_SCAN_FORWARD 1
#define SW_V2_SCAN_MORE 2
size_t sw_v2_pack_scan(uint8_t *out, uint16_t sweep_id, uint32_t sweep_start_us, int flags,
                       const sw_v2_detection_t *dets, size_t n);
/* returns the number of detections (or -1 if malformed); dets must hold SW_V2_MAX_DETECTIONS */
int sw_v2_unpack_scan(const uint8_t *p, size_t n, uint16_t *sweep_id, uint32_t *sweep_start_us,
                      int *flags, sw_v2_detection_t *dets);
size_t sw_v2_pack_odometry(uint8_t *out, int32_t steps_right, int32_t steps_left, int32_t rate_right_usps,
                           int32_t rate_left_usps);
size_t sw_v2_pack_heartbeat(uint8_t *out, uint16_t fw_version, int auto_mode, int verbose, uint16_t battery_mv);
size_t sw_v2_pack_ack(uint8_t *out, uint16_t acked_seq, uint8_t cmd, uint8_t status);

#ifdef __cplusplus
}
#endif
#endif
