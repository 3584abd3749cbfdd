// swarm_fg v2 gateway: Teensy 3.2 + RFM69HW on USB. Radio packets from the robots are v2 frames
// (unstuffed, CRC-checked again here); the gateway forwards them to USB as 0x00 COBS(frame) 0x00.
// Host -> robot: the USB stream is decoded with the core's receiver and each COMMAND frame is
// radioed to its destination (0 = broadcast). The gateway never retries: acknowledgement and
// retransmission are end to end between host and robot (PROTOCOL.md §2.4).
//
// Build: Teensyduino (Teensy 3.2, 96 MHz), libraries plainRFM69; copy or symlink
// ../core/swarm_v2.{h,c} into this folder (the Arduino IDE only compiles the sketch folder).
#include <SPI.h>
#include <plainRFM69.h>

extern "C" {
#include "swarm_v2.h"
}

#define FREQUENCY_MHZ 915
#define SLAVE_SELECT_PIN 10
#define RESET_PIN 1
#define DIO2_PIN 2
#define RADIO_MAX 64  // plainRFM69 payload

plainRFM69 rfm = plainRFM69(SLAVE_SELECT_PIN);
static sw_v2_rx_t usb_rx;
static uint8_t radio_buf[RADIO_MAX + 1];  // + address byte (the 2018 gateway's buffer was one short)
static uint8_t wire[SW_V2_MAX_WIRE];
static uint16_t gw_seq = 0;
static uint32_t radio_crc_errors = 0;

void interrupt_RFM() { rfm.poll(); }

void setup() {
  Serial.begin(115200);
  SPI.begin();
  bareRFM69::reset(RESET_PIN);
  rfm.setRecommended();
  rfm.setPacketType(true, true);  // variable length, address filtering (node or broadcast 0)
  rfm.setNodeAddress(SW_V2_GATEWAY_ID);
  rfm.setBufferSize(10);
  rfm.setPacketLength(RADIO_MAX);
  rfm.setFrequency((uint32_t)FREQUENCY_MHZ * 1000 * 1000);
  rfm.baud300000();
  rfm.setPALevel(RFM69_PA_LEVEL_PA1_ON | RFM69_PA_LEVEL_PA2_ON, 31);
  rfm.setPreambleSize(5);
  rfm.setDioMapping1(RFM69_PACKET_DIO_2_AUTOMODE);
  pinMode(DIO2_PIN, INPUT);
  SPI.usingInterrupt(DIO2_PIN);
  attachInterrupt(DIO2_PIN, interrupt_RFM, CHANGE);
  sw_v2_rx_init(&usb_rx);
  rfm.receive();
}

// Radio packet = [dest][unstuffed v2 frame]; frames longer than one radio packet are not sent
// by the robots (a SCAN carries at most 3 detections per radio packet: 10 + 8 + 3*14 + 4 = 64).
static void forward_radio_packet(const uint8_t *pkt, int len) {
  sw_v2_frame_t f;
  if (len < 2 || sw_v2_parse(pkt + 1, (size_t)(len - 1), &f) != SW_V2_OK) {
    radio_crc_errors++;
    return;
  }
  // re-wrap the exact frame bytes (its CRC is end to end from the robot)
  int k = sw_cobs_encode(pkt + 1, (size_t)(len - 1), wire + 1, sizeof(wire) - 2);
  if (k < 0) return;
  wire[0] = 0;
  wire[k + 1] = 0;
  Serial.write(wire, (size_t)k + 2);
}

static void send_to_radio(const sw_v2_frame_t *f, const uint8_t *raw, size_t n) {
  if (n > RADIO_MAX) return;  // host commands are short (SET_CONSTS: 10 + 1 + 36 + 4 = 51 bytes)
  while (!rfm.canSend()) {
  }
  rfm.sendAddressedVariable(f->dst, (void *)raw, n);
}

void loop() {
  if (rfm.available()) {
    int len = rfm.read(radio_buf);
    forward_radio_packet(radio_buf, len);
  }
  while (Serial.available() > 0) {
    uint8_t b = (uint8_t)Serial.read();
    if (sw_v2_rx_push(&usb_rx, b) && usb_rx.last.type == SW_V2_COMMAND) {
      size_t n = (size_t)usb_rx.last.payload_len + SW_V2_HEADER_SIZE + SW_V2_CRC_SIZE;
      send_to_radio(&usb_rx.last, usb_rx.frame, n);
    }
  }
  static uint32_t last_hb = 0;
  if (millis() - last_hb >= 1000) {  // the gateway's own heartbeat: link counters for the host
    uint8_t p[6];
    last_hb = millis();
    size_t n = sw_v2_pack_heartbeat(p, 0x0200, 0, 0, (uint16_t)(radio_crc_errors & 0xFFFF));
    int k = sw_v2_encode(SW_V2_HEARTBEAT, SW_V2_GATEWAY_ID, SW_V2_HOST_ID, gw_seq++, micros(), p, n, wire, sizeof wire);
    if (k > 0) Serial.write(wire, (size_t)k);
  }
}
