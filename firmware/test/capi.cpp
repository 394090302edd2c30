// C interface to the board logic for the host tests (tests/test_firmware.py loads it with
// ctypes after compiling it natively with g++ from the same sources as the firmware).
#include <string.h>

#include "../board.h"
#include "../protocol.h"

namespace {
uint8_t tx[1 << 16];
size_t tx_len = 0;

void capture(const uint8_t* data, uint8_t len) {
  if (tx_len + len <= sizeof tx) {
    memcpy(tx + tx_len, data, len);
    tx_len += len;
  }
}

const uint8_t boot_dither[gp::N_FINGERS] = {10, 20, 20, 20, 20};  // pins.h's
gp::Board board(capture, 0, 18000, boot_dither);
}  // namespace

extern "C" {

unsigned gl_crc16(const uint8_t* data, size_t len) { return gp::crc16(data, len); }
size_t gl_cobs_encode(const uint8_t* in, size_t len, uint8_t* out) {
  return gp::cobs_encode(in, len, out);
}
long gl_cobs_decode(const uint8_t* in, size_t len, uint8_t* out) {
  return gp::cobs_decode(in, len, out);
}
int gl_f64_to_cdeg(const uint8_t* p, int16_t* cdeg) { return gp::f64_to_cdeg(p, cdeg); }

void gl_begin() {
  board.begin();
  tx_len = 0;
}
void gl_receive(const uint8_t* data, size_t len) {
  for (size_t i = 0; i < len; ++i) board.receive(data[i]);
}
int gl_due(uint32_t now_us) { return board.due(now_us); }
void gl_tick(const uint16_t* counts) { board.tick(counts); }
// Moves the frames the board sent since the last call into out; returns their length.
size_t gl_take_tx(uint8_t* out, size_t cap) {
  const size_t n = tx_len < cap ? tx_len : cap;
  memcpy(out, tx, n);
  memmove(tx, tx + n, tx_len - n);
  tx_len -= n;
  return n;
}
void gl_servo(int16_t* out) { memcpy(out, board.servo_cdeg(), sizeof(int16_t) * gp::N_FINGERS); }
void gl_dither(uint8_t* out) { memcpy(out, board.dither_counts(), gp::N_FINGERS); }
int gl_armed() { return board.armed(); }
int gl_latched() { return board.latched(); }
int gl_settling() { return board.settling(); }
void gl_restarted(uint8_t cause) { board.restarted(cause); }
}
