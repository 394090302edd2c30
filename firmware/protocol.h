// Serial protocol between graspilc and the board: framing and message layouts.
// Mirror of src/graspilc/hands/protocol.py; docs/protocol.md has the byte layouts.
// Frame on the wire: COBS(header | body | crc16) 0x00, little-endian fields,
// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over header and body.
#ifndef GRASPILC_PROTOCOL_H
#define GRASPILC_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

namespace gp {

const uint8_t PROTOCOL_VERSION = 1;
const uint8_t FIRMWARE_MAJOR = 2;
const uint8_t FIRMWARE_MINOR = 1;  // 1: DITHER
const uint8_t FIRMWARE_PATCH = 0;
const uint8_t N_FINGERS = 5;
const uint8_t ADC_BITS = 10;

// After RESET the board holds every finger open this long before its first telemetry, so
// that a trial never starts from the force the last grasp left on the pads.
const uint32_t RESET_SETTLE_US = 500000;

const uint8_t HEADER_LEN = 4;  // version u8, type u8, seq u16
const uint8_t CRC_LEN = 2;
const uint8_t MAX_BODY = 58;  // TELEMETRY
const uint8_t MAX_PAYLOAD = HEADER_LEN + MAX_BODY + CRC_LEN;
const uint8_t MAX_ENCODED = MAX_PAYLOAD + 1;  // COBS adds one byte below 254 bytes

enum MsgType {
  MSG_HELLO = 0x01,      // host: empty
  MSG_CONFIGURE = 0x02,  // host: Config (14 bytes)
  MSG_COMMAND = 0x03,    // host: 5 x float64 degrees
  MSG_RESET = 0x04,      // host: has_seed u8, seed u64 (for emulated backends); clears the
                         // fault latch, holds the hand open RESET_SETTLE_US, then arms
                         // and reports tick 0
  MSG_RELEASE = 0x05,    // host: empty; open every finger and disarm
  MSG_DITHER = 0x06,     // host: 5 x u8 pulse dither (Timer1 counts of 0.5 us), answered
                         // by ACK; until the next boot (pins.h's DITHER_COUNTS at boot)
  MSG_INFO = 0x81,       // board: protocol, fw major/minor/patch, fingers, adc bits, hard range
  MSG_CONFIG = 0x82,     // board: the accepted Config, echoed
  MSG_TELEMETRY = 0x83,  // board: one per tick
  MSG_FAULT = 0x84,      // board: code u8, detail u16
  MSG_ACK = 0x85         // board: acked seq u16, acked type u8 (RELEASE, DITHER)
};

const uint8_t BODY_CONFIG = 14;
const uint8_t BODY_COMMAND = 40;
const uint8_t BODY_RESET = 9;
const uint8_t BODY_INFO = 10;
const uint8_t BODY_TELEMETRY = 58;
const uint8_t BODY_FAULT = 3;
const uint8_t BODY_ACK = 3;
const uint8_t BODY_DITHER = 5;
// Largest pulse dither DITHER accepts (counts of 0.5 us): 20 us, twice the SG90's dead band.
const uint8_t MAX_DITHER_COUNTS = 40;

// Telemetry fault bits: the values of graspilc.hands.base.Fault.
enum FaultBit {
  FAULT_WATCHDOG = 1,     // latched: no valid command for watchdog_periods
  FAULT_FORCE_LIMIT = 2,  // the reflex held a finger this tick
  FAULT_LOST_FRAMES = 4,  // a damaged, invalid or stale frame arrived since the last telemetry
  FAULT_SENSOR = 16       // set by the emulator's backend only
};

enum FaultCode {
  CODE_WATCHDOG = 1,
  CODE_BAD_FRAME = 2,
  CODE_BAD_MESSAGE = 3,
  CODE_BAD_CONFIG = 4,  // detail: index of the first bad Config field
  CODE_STALE = 5,       // a COMMAND whose seq is not newer than the last one; detail: its seq
  CODE_RESTARTED = 6,   // sent once at boot; detail: the reset cause (MCUSR, 8 = watchdog)
  CODE_BAD_DITHER = 7   // DITHER refused (above MAX_DITHER_COUNTS); detail: the finger
};

struct Config {
  uint32_t period_us;         // sample period
  uint16_t watchdog_periods;  // ticks without a new command before the hand opens
  uint16_t reflex_counts;     // a finger at or above these ADC counts may not close
  int16_t min_cdeg;           // servo range, centidegrees (within the hard range)
  int16_t max_cdeg;
  int16_t open_cdeg;  // release position
};

uint16_t crc16(const uint8_t* data, size_t len);
// Writes at most len + len / 254 + 1 bytes; returns the encoded length.
size_t cobs_encode(const uint8_t* in, size_t len, uint8_t* out);
// Returns the decoded length, or -1 for a damaged block; out holds at least len bytes.
long cobs_decode(const uint8_t* in, size_t len, uint8_t* out);

// Positions travel as IEEE 754 binary64 degrees, so the host's commands reach an emulated
// backend bit for bit; the AVR has no 64-bit float, so both conversions are integer-only.
// Little-endian binary64 degrees to centidegrees, rounded half away from zero and saturated
// to int16; false for NaN or infinity.
bool f64_to_cdeg(const uint8_t* p, int16_t* cdeg);
// Centidegrees to the nearest binary64 of cdeg / 100, little-endian.
void cdeg_to_f64(int16_t cdeg, uint8_t* p);

inline uint16_t get_u16(const uint8_t* p) { return (uint16_t)(p[0] | (uint16_t)p[1] << 8); }
inline int16_t get_i16(const uint8_t* p) { return (int16_t)get_u16(p); }
inline uint32_t get_u32(const uint8_t* p) {
  return (uint32_t)get_u16(p) | (uint32_t)get_u16(p + 2) << 16;
}
inline void put_u16(uint8_t* p, uint16_t v) {
  p[0] = (uint8_t)v;
  p[1] = (uint8_t)(v >> 8);
}
inline void put_u32(uint8_t* p, uint32_t v) {
  put_u16(p, (uint16_t)v);
  put_u16(p + 2, (uint16_t)(v >> 16));
}

}  // namespace gp

#endif
