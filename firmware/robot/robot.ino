// swarm_fg v2 robot firmware: Teensy 3.2, RFM69HW, two DRV8834 steppers, SG92R sweep servo,
// two phototransistors into the Teensy Audio FFT (same hardware as the 2018 robots).
// Differences from the 2018 firmware: v2 frames (CRC-32, sequence numbers, microsecond
// timestamps), per-detection sample times and quality, executed step counts in ODOMETRY,
// acknowledged commands executed once, the fixed peak detection of core/sweep.c, and no
// blocking reply loop. The sweep, FFT and behaviour constants are the 2018 ones.
//
// Build: Teensyduino (Teensy 3.2, 96 MHz), libraries Audio, PWMServo, plainRFM69, EEPROM;
// copy or symlink ../core/*.{h,c} into this folder.
#include <Audio.h>
#include <EEPROM.h>
#include <PWMServo.h>
#include <SPI.h>
#include <plainRFM69.h>

extern "C" {
#include "sweep.h"
#include "swarm_v2.h"
}

// ---- pins (PCB, hardware reference §0)
#define SLAVE_SELECT_PIN 10
#define RESET_PIN 1
#define DIO2_PIN 0
#define SERVO_PIN 3
#define BEACON_PIN 6
#define STEP_R 23
#define DIR_R 21
#define STEP_L 22
#define DIR_L 20

// ---- sweep (detectorDriver.ino)
#define SERVO_SPEED 2
#define SERVO_LAG_COMP 8
#define SERVO_SCALE_FACTOR 0.95f
static const int FREQ_BINS[SW_NUM_BINS] = {23, 28, 33, 37, 42};
#define MAX_PEAKS 10
#define SCAN_DETS_PER_PACKET 3  // 10 + 8 + 3 * 14 + 4 = 64 bytes = one radio packet

AudioInputAnalogStereo adcs(A2, A3);
AudioAnalyzeFFT1024 fft0, fft1;
AudioConnection c0(adcs, 0, fft0, 0), c1(adcs, 1, fft1, 0);
PWMServo servo;
plainRFM69 rfm = plainRFM69(SLAVE_SELECT_PIN);
IntervalTimer stepTimer;

struct EepromData {  // 36 bytes, the 2018 layout (PROTOCOL.md §1)
  uint8_t NodeID;
  bool Verbose;
  uint32_t TargetSeparation;
  float AttractionConst, RepulsionConst, SensorCalib1, SensorCalib2;
  uint32_t AngularVelocityConst, LinearVelocityConst, Freq;
};
static EepromData cfg;
static const uint32_t MAGIC = 0x87654321u;

static float raw_data[SW_SWEEP_ROWS * SW_NUM_BINS];
static uint32_t row_time_us[SW_SWEEP_ROWS];
static int pos = 0, dir = 1;
static uint16_t sweep_id = 0, seq = 0, last_cmd_seq = 0xFFFF;
static uint32_t sweep_start_us = 0;
static bool auto_mode = false, have_cmd_seq = false;

// ---- steppers: the 2018 300 us tick and 1024 counter, plus executed step counters
static volatile int32_t steps_r = 0, steps_l = 0;
static volatile int period_r = 0, period_l = 0, sign_r = 0, sign_l = 0;
static volatile uint16_t tick = 0;
static volatile bool level_r = false, level_l = false;

static void stepISR() {
  tick = (tick + 1) & 1023;
  if (period_r && tick % period_r == 0) {
    level_r = !level_r;
    digitalWriteFast(STEP_R, level_r);
    if (level_r) steps_r += sign_r;
  }
  if (period_l && tick % period_l == 0) {
    level_l = !level_l;
    digitalWriteFast(STEP_L, level_l);
    if (level_l) steps_l += sign_l;
  }
}

// executed step rate of a period (steps/s * 1e6): ceil(1024/p) toggles per 1024 ticks, 2 per step
static int32_t rate_usps(int period, int sign) {
  if (!period) return 0;
  int toggles = (1024 + period - 1) / period;
  return (int32_t)(sign * (toggles * 1e6 / 2.0 / 0.3072));
}

static void sendFrame(uint8_t type, const uint8_t *p, size_t n) {
  uint8_t raw[SW_V2_MAX_FRAME];
  // the radio carries the unstuffed frame; the gateway stuffs it for USB
  raw[0] = SW_V2_VERSION;
  raw[1] = type;
  raw[2] = cfg.NodeID;
  raw[3] = SW_V2_HOST_ID;
  sw_put_u16(raw + 4, seq++);
  sw_put_u32(raw + 6, micros());
  memcpy(raw + SW_V2_HEADER_SIZE, p, n);
  sw_put_u32(raw + SW_V2_HEADER_SIZE + n, sw_crc32(raw, SW_V2_HEADER_SIZE + n));
  while (!rfm.canSend()) {
  }
  rfm.sendAddressedVariable(SW_V2_GATEWAY_ID, raw, SW_V2_HEADER_SIZE + n + SW_V2_CRC_SIZE);
}

static void sendOdometry() {
  uint8_t p[16];
  noInterrupts();
  int32_t sr = steps_r, sl = steps_l;
  interrupts();
  sendFrame(SW_V2_ODOMETRY, p, sw_v2_pack_odometry(p, sr, sl, rate_usps(period_r, sign_r), rate_usps(period_l, sign_l)));
}

static void setSpeeds(int r, int l) {  // positive = forward on both wheels
  int ar = r < 0 ? -r : r, al = l < 0 ? -l : l;
  noInterrupts();
  period_r = (ar && ar <= 1024) ? 1024 / ar : 0;
  period_l = (al && al <= 1024) ? 1024 / al : 0;
  sign_r = r > 0 ? 1 : -1;
  sign_l = l > 0 ? 1 : -1;
  interrupts();
  digitalWriteFast(DIR_R, r > 0);
  digitalWriteFast(DIR_L, l < 0);  // left stepper is mounted backwards
  sendOdometry();                  // every speed change is reported at once
}

static void setBeacon(uint32_t freq) {
  if (freq < 733) return;  // FTM0 is 16-bit: lower frequencies overflow MOD
  FTM0_SC = 0;
  FTM0_CNT = 0;
  FTM0_MOD = 48000000 / freq;
  FTM0_C4SC = 0b10101000;
  FTM0_C4V = FTM0_MOD / 2;
  FTM0_SC = 0b011001000;
  CORE_PIN6_CONFIG = PORT_PCR_MUX(4) | PORT_PCR_DSE | PORT_PCR_SRE;
}

static void processTargets(const sw_peak_t *peaks, int n) {  // swarm.ino processTargets + calcMovement
  float ffwd = 0, fside = 0, s = (float)cfg.TargetSeparation;
  for (int i = 0; i < n; i++) {
    float d = peaks[i].magnitude;  // cm after magnitude_to_cm
    if (d == 0 || d >= 1.5f * s) continue;
    float f = (d - s) * (d > s ? cfg.AttractionConst : cfg.RepulsionConst);
    ffwd += f * cosf(peaks[i].direction * 0.01745f);
    fside += f * sinf(peaks[i].direction * 0.01745f);
  }
  if (ffwd == 0 && fside == 0) {
    setSpeeds(0, 0);
    return;
  }
  float a = 1.5708f - atan2f(ffwd, fside), mag = hypotf(ffwd, fside);
  while (a > PI / 2) { a -= PI; mag = -mag; }
  while (a < -PI / 2) { a += PI; mag = -mag; }
  int ang = constrain((int)(cfg.AngularVelocityConst * a), -300, 300);
  int lin = constrain((int)(cfg.LinearVelocityConst * mag * cosf(a)), -400, 400);
  setSpeeds(lin - ang, lin + ang);
}

static void finishSweep() {
  sw_peak_params_t prm;
  sw_peak_t peaks[MAX_PEAKS];
  sw_v2_detection_t dets[MAX_PEAKS];
  sw_peak_params_default(&prm);
  sw_sweep_close(raw_data, row_time_us, dir < 0);  // dir has already turned: dir < 0 ends a forward half-sweep
  int n = sw_find_peaks(raw_data, &prm, peaks, MAX_PEAKS);
  for (int i = 0; i < n; i++) {
    float strength = peaks[i].magnitude;
    float cm = sw_magnitude_to_cm(strength, cfg.SensorCalib1, cfg.SensorCalib2);
    dets[i].dt_us = row_time_us[peaks[i].row] - sweep_start_us;
    dets[i].range_mm = (cfg.SensorCalib1 == 1.0f && cfg.SensorCalib2 == 1.0f) ? 0 : (uint16_t)constrain(cm * 10.0f, 1, 65535);
    dets[i].direction_cdeg = (uint16_t)(peaks[i].direction * 100);
    dets[i].bin = (uint8_t)peaks[i].bin;
    dets[i].quality = peaks[i].quality;
    dets[i].magnitude = strength;
    peaks[i].magnitude = cm;  // the behaviour works in cm, as in 2018
  }
  if (cfg.Verbose) {  // one SCAN frame per radio packet (3 detections each), same sweep id
    uint8_t p[SW_V2_MAX_PAYLOAD];
    for (int i = 0; i == 0 || i < n; i += SCAN_DETS_PER_PACKET) {
      int k = min(SCAN_DETS_PER_PACKET, n - i);
      int flags = (dir < 0 ? SW_V2_SCAN_FORWARD : 0) | (i + k < n ? SW_V2_SCAN_MORE : 0);
      sendFrame(SW_V2_SCAN, p, sw_v2_pack_scan(p, sweep_id, sweep_start_us, flags, dets + i, k < 0 ? 0 : k));
    }
  }
  if (auto_mode) processTargets(peaks, n);
  sweep_id++;
}

static void sweepStep() {
  if (!(fft0.available() && fft1.available())) return;  // (the 2018 race: see the reference §1.4)
  uint32_t now = micros();
  if ((dir > 0 && pos == 0) || (dir < 0 && pos == 180)) sweep_start_us = now;
  float front[SW_NUM_BINS], back[SW_NUM_BINS];
  for (int i = 0; i < SW_NUM_BINS; i++) {
    front[i] = fft0.read(FREQ_BINS[i]);
    back[i] = fft1.read(FREQ_BINS[i]);
  }
  sw_sweep_store(raw_data, row_time_us, pos, now, front, back);
  pos += SERVO_SPEED * dir;
  servo.write((int)((180 - (pos + SERVO_LAG_COMP * dir)) * SERVO_SCALE_FACTOR));
  if (pos > 178 || pos < 2) {
    dir = -dir;
    finishSweep();
  }
}

static void ack(uint16_t cmd_seq, uint8_t cmd, uint8_t status, bool spread) {
  uint8_t p[4];
  if (spread) delay(random(50));  // spread the ACKs of a broadcast
  sendFrame(SW_V2_ACK, p, sw_v2_pack_ack(p, cmd_seq, cmd, status));
}

static void handleCommand(const sw_v2_frame_t *f) {
  if (f->type != SW_V2_COMMAND || f->payload_len < 1) return;
  uint8_t cmd = f->payload[0];
  const uint8_t *args = f->payload + 1;
  size_t nargs = f->payload_len - 1;
  bool bc = f->dst == 0;
  if (have_cmd_seq && f->seq == last_cmd_seq) {  // a retransmission: ACK again, do not execute twice
    ack(f->seq, cmd, SW_V2_ACK_OK, bc);
    return;
  }
  have_cmd_seq = true;
  last_cmd_seq = f->seq;
  uint8_t status = SW_V2_ACK_OK;
  switch (cmd) {
    case SW_CMD_DRIVE:
      if (nargs != 8) { status = SW_V2_ACK_BAD_ARGS; break; }
      auto_mode = false;
      setSpeeds((int32_t)sw_get_u32(args), (int32_t)sw_get_u32(args + 4));
      break;
    case SW_CMD_STOP:
      auto_mode = false;
      setSpeeds(0, 0);
      break;
    case SW_CMD_AUTO:
      auto_mode = true;
      setSpeeds(0, 0);
      break;
    case SW_CMD_DUMP:
      // every robot answers a broadcast DUMP: spread the answers as the ACKs are spread, and keep
      // CONFIG and its ACK back to back (the host takes the CONFIG numbered right before the ACK)
      if (bc) delay(random(50));
      sendFrame(SW_V2_CONFIG, (const uint8_t *)&cfg, sizeof cfg);
      break;
    case SW_CMD_SET_CONSTS:
      if (nargs != sizeof cfg) { status = SW_V2_ACK_BAD_ARGS; break; }
      memcpy(&cfg, args, sizeof cfg);
      EEPROM.put(0, cfg);
      EEPROM.put(sizeof cfg, MAGIC);
      rfm.setNodeAddress(cfg.NodeID);
      setBeacon(cfg.Freq);
      break;
    default:
      status = SW_V2_ACK_UNSUPPORTED;
  }
  ack(f->seq, cmd, status, bc && cmd != SW_CMD_DUMP);
}

void interrupt_RFM() { rfm.poll(); }

void setup() {
  uint32_t magic;
  EEPROM.get(0, cfg);
  EEPROM.get(sizeof cfg, magic);
  if (magic != MAGIC) {
    cfg = EepromData{254, true, 25, 1.0f, 2.0f, 1.0f, 1.0f, 50, 10, 1000};
    EEPROM.put(0, cfg);
    EEPROM.put(sizeof cfg, MAGIC);
  }
  randomSeed(cfg.NodeID);
  AudioMemory(20);
  servo.attach(SERVO_PIN);
  pinMode(STEP_R, OUTPUT); pinMode(DIR_R, OUTPUT); pinMode(STEP_L, OUTPUT); pinMode(DIR_L, OUTPUT);
  stepTimer.priority(145);
  stepTimer.begin(stepISR, 300);
  SPI.begin();
  bareRFM69::reset(RESET_PIN);
  rfm.setRecommended();
  rfm.setPacketType(true, true);
  rfm.setNodeAddress(cfg.NodeID);
  rfm.setBufferSize(10);
  rfm.setPacketLength(64);
  rfm.setFrequency((uint32_t)915 * 1000 * 1000);
  rfm.baud300000();
  rfm.setPALevel(RFM69_PA_LEVEL_PA1_ON | RFM69_PA_LEVEL_PA2_ON, 31);
  rfm.setPreambleSize(5);
  rfm.setDioMapping1(RFM69_PACKET_DIO_2_AUTOMODE);
  pinMode(DIO2_PIN, INPUT);
  SPI.usingInterrupt(DIO2_PIN);
  attachInterrupt(DIO2_PIN, interrupt_RFM, CHANGE);
  rfm.receive();
  setBeacon(cfg.Freq);
  setSpeeds(0, 0);
  uint8_t p[6];
  sendFrame(SW_V2_HEARTBEAT, p, sw_v2_pack_heartbeat(p, 0x0200, 0, cfg.Verbose, 0));
  sendFrame(SW_V2_CONFIG, (const uint8_t *)&cfg, sizeof cfg);
}

void loop() {
  static uint32_t last_odo = 0, last_hb = 0;
  uint8_t pkt[65];
  sweepStep();
  if (rfm.available()) {
    int len = rfm.read(pkt);  // [dest][frame]
    sw_v2_frame_t f;
    if (len > 1 && sw_v2_parse(pkt + 1, (size_t)(len - 1), &f) == SW_V2_OK) handleCommand(&f);
  }
  if (millis() - last_odo >= 100) {
    last_odo = millis();
    sendOdometry();
  }
  if (millis() - last_hb >= 1000) {
    uint8_t p[6];
    last_hb = millis();
    sendFrame(SW_V2_HEARTBEAT, p, sw_v2_pack_heartbeat(p, 0x0200, auto_mode, cfg.Verbose, 0));
  }
}
