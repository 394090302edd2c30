#include "board.h"

namespace gp {

namespace {
bool is_newer(uint16_t seq, uint16_t last) {
  const uint16_t d = (uint16_t)(seq - last);
  return d != 0 && d < 0x8000;
}
}  // namespace

Board::Board(WriteFn write, int16_t hard_min_cdeg, int16_t hard_max_cdeg,
             const uint8_t boot_dither[N_FINGERS])
    : write_(write), hard_min_(hard_min_cdeg), hard_max_(hard_max_cdeg) {
  for (uint8_t i = 0; i < N_FINGERS; ++i) boot_dither_[i] = boot_dither[i];
  begin();
}

void Board::begin() {
  config_.period_us = 56800;
  config_.watchdog_periods = 10;
  config_.reflex_counts = 840;  // 18 N with the default FSR divider (graspilc.hands.fsr)
  config_.min_cdeg = hard_min_;
  config_.max_cdeg = hard_max_;
  config_.open_cdeg = hard_min_;
  for (uint8_t i = 0; i < N_FINGERS; ++i) dither_[i] = boot_dither_[i];
  rx_len_ = 0;
  rx_overflow_ = false;
  rx_errors_ = 0;
  rx_error_ = false;
  tx_seq_ = 0;
  ack_seq_ = 0;
  fresh_ = false;
  latched_ = false;
  missed_ = 0;
  tick_ = 0;
  next_us_ = 0;
  tick_now_ = true;
  settle_ = 0;
  for (uint8_t i = 0; i < N_FINGERS; ++i) applied_[i] = config_.open_cdeg;
  open_all();
  servo_changed_ = true;  // write the open position once at boot
}

void Board::restarted(uint8_t reset_cause) { fault(CODE_RESTARTED, reset_cause); }

void Board::receive(uint8_t byte) {
  if (byte == 0) {
    if (rx_overflow_) {
      reject(CODE_BAD_FRAME, 0);
    } else if (rx_len_ > 0) {
      process();
    }
    rx_len_ = 0;
    rx_overflow_ = false;
  } else if (rx_len_ == MAX_ENCODED) {
    rx_overflow_ = true;
  } else {
    rx_[rx_len_++] = byte;
  }
}

void Board::process() {
  uint8_t p[MAX_ENCODED];
  const long n = cobs_decode(rx_, rx_len_, p);
  if (n < HEADER_LEN + CRC_LEN || get_u16(p + n - CRC_LEN) != crc16(p, (size_t)n - CRC_LEN)) {
    reject(CODE_BAD_FRAME, 0);
    return;
  }
  const uint8_t version = p[0];
  const uint8_t type = p[1];
  const uint8_t body_len = (uint8_t)(n - HEADER_LEN - CRC_LEN);
  uint8_t expected = 0xFF;
  switch (type) {
    case MSG_HELLO:
    case MSG_RELEASE:
      expected = 0;
      break;
    case MSG_RESET:
      expected = BODY_RESET;
      break;
    case MSG_CONFIGURE:
      expected = BODY_CONFIG;
      break;
    case MSG_COMMAND:
      expected = BODY_COMMAND;
      break;
    case MSG_DITHER:
      expected = BODY_DITHER;
      break;
  }
  if (version != PROTOCOL_VERSION || body_len != expected) {
    reject(CODE_BAD_MESSAGE, (uint16_t)((uint16_t)type << 8 | version));
    return;
  }
  dispatch(type, get_u16(p + 2), p + HEADER_LEN);
}

void Board::dispatch(uint8_t type, uint16_t seq, const uint8_t* body) {
  switch (type) {
    case MSG_HELLO: {
      uint8_t b[BODY_INFO] = {PROTOCOL_VERSION, FIRMWARE_MAJOR, FIRMWARE_MINOR,
                              FIRMWARE_PATCH,   N_FINGERS,      ADC_BITS};
      put_u16(b + 6, (uint16_t)hard_min_);
      put_u16(b + 8, (uint16_t)hard_max_);
      send(MSG_INFO, b, BODY_INFO);
      break;
    }
    case MSG_CONFIGURE:
      configure(body);
      break;
    case MSG_COMMAND:
      if (!is_newer(seq, ack_seq_)) {  // duplicate or late: never let an old command act
        reject(CODE_STALE, seq);
        return;
      }
      {
        int16_t target[N_FINGERS];
        for (uint8_t i = 0; i < N_FINGERS; ++i) {
          if (!f64_to_cdeg(body + 8 * i, &target[i])) {
            reject(CODE_BAD_MESSAGE, (uint16_t)((uint16_t)MSG_COMMAND << 8 | PROTOCOL_VERSION));
            return;
          }
        }
        for (uint8_t i = 0; i < N_FINGERS; ++i) target_[i] = target[i];
      }
      ack_seq_ = seq;
      fresh_ = true;
      break;
    case MSG_RESET:
      open_all();
      latched_ = false;
      // Arms after holding the hand open: the first telemetry of a trial must not show the
      // force the last grasp left on the pads (the fingers take time to let go).
      settle_ = (uint8_t)((RESET_SETTLE_US + config_.period_us - 1) / config_.period_us);
      rx_error_ = false;
      tick_ = 0;
      missed_ = 0;
      ack_seq_ = seq;
      fresh_ = true;
      tick_now_ = true;
      break;
    case MSG_RELEASE: {
      open_all();
      uint8_t b[BODY_ACK];
      put_u16(b, seq);
      b[2] = MSG_RELEASE;
      send(MSG_ACK, b, BODY_ACK);
      break;
    }
    case MSG_DITHER: {
      for (uint8_t i = 0; i < N_FINGERS; ++i) {
        if (body[i] > MAX_DITHER_COUNTS) {
          fault(CODE_BAD_DITHER, i);
          return;
        }
      }
      for (uint8_t i = 0; i < N_FINGERS; ++i) dither_[i] = body[i];
      servo_changed_ = true;  // the pulse generator takes the new dither with the positions
      uint8_t b[BODY_ACK];
      put_u16(b, seq);
      b[2] = MSG_DITHER;
      send(MSG_ACK, b, BODY_ACK);
      break;
    }
  }
}

void Board::configure(const uint8_t* body) {
  Config c;
  c.period_us = get_u32(body);
  c.watchdog_periods = get_u16(body + 4);
  c.reflex_counts = get_u16(body + 6);
  c.min_cdeg = get_i16(body + 8);
  c.max_cdeg = get_i16(body + 10);
  c.open_cdeg = get_i16(body + 12);
  uint16_t bad = 0xFFFF;  // index of the first field out of range
  if (c.period_us < MIN_PERIOD_US || c.period_us > MAX_PERIOD_US) {
    bad = 0;
  } else if (c.watchdog_periods == 0) {
    bad = 1;
  } else if (c.reflex_counts > (1u << ADC_BITS)) {
    bad = 2;
  } else if (c.min_cdeg < hard_min_) {
    bad = 3;
  } else if (c.max_cdeg > hard_max_ || c.max_cdeg < c.min_cdeg) {
    bad = 4;
  } else if (c.open_cdeg < c.min_cdeg || c.open_cdeg > c.max_cdeg) {
    bad = 5;
  }
  if (bad != 0xFFFF) {
    fault(CODE_BAD_CONFIG, bad);
    return;
  }
  config_ = c;
  open_all();  // new limits: start from the open hand, armed again only by RESET
  tick_now_ = true;
  send(MSG_CONFIG, body, BODY_CONFIG);
}

bool Board::due(uint32_t now_us) {
  if (tick_now_) {
    tick_now_ = false;
    next_us_ = now_us + config_.period_us;
    return true;
  }
  if ((int32_t)(now_us - next_us_) < 0) return false;
  next_us_ += config_.period_us;
  // More than a period late (should not happen): restart the clock instead of bursting.
  if ((int32_t)(now_us - next_us_) >= 0) next_us_ = now_us + config_.period_us;
  return true;
}

void Board::tick(const uint16_t counts[N_FINGERS]) {
  apply(counts);
  if (settle_ > 0) {
    if (--settle_ == 0) {  // the next tick is tick 0, with the hand open
      for (uint8_t i = 0; i < N_FINGERS; ++i) target_[i] = config_.open_cdeg;
      armed_ = true;
      fresh_ = true;
    }
    return;
  }
  report(counts);
}

void Board::apply(const uint16_t counts[N_FINGERS]) {
  if (armed_) {
    if (fresh_) {
      missed_ = 0;
    } else if (++missed_ >= config_.watchdog_periods) {
      trip_watchdog();
    }
  }
  fresh_ = false;
  for (uint8_t i = 0; i < N_FINGERS; ++i) {
    int16_t want = armed_ ? target_[i] : config_.open_cdeg;
    // Over the limit a finger may open but not close.
    if (counts[i] >= config_.reflex_counts && want > applied_[i]) want = applied_[i];
    if (want < config_.min_cdeg) want = config_.min_cdeg;
    if (want > config_.max_cdeg) want = config_.max_cdeg;
    if (want != applied_[i]) servo_changed_ = true;
    applied_[i] = want;
  }
}

void Board::report(const uint16_t counts[N_FINGERS], uint8_t extra_faults) {
  // FORCE_LIMIT flags the forces reported here, as the host's test force_n > limit would.
  uint8_t reflex_mask = 0;
  for (uint8_t i = 0; i < N_FINGERS; ++i) {
    if (counts[i] >= config_.reflex_counts) reflex_mask |= (uint8_t)(1u << i);
  }
  uint8_t b[BODY_TELEMETRY];
  put_u32(b, tick_);
  put_u16(b + 4, ack_seq_);
  b[6] = (uint8_t)(extra_faults | (latched_ ? FAULT_WATCHDOG : 0) |
                   (reflex_mask ? FAULT_FORCE_LIMIT : 0) | (rx_error_ ? FAULT_LOST_FRAMES : 0));
  b[7] = reflex_mask;
  for (uint8_t i = 0; i < N_FINGERS; ++i) {
    put_u16(b + 8 + 2 * i, counts[i]);
    cdeg_to_f64(applied_[i], b + 18 + 8 * i);
  }
  send(MSG_TELEMETRY, b, BODY_TELEMETRY);
  rx_error_ = false;
  ++tick_;
}

bool Board::take_servo_change() {
  const bool changed = servo_changed_;
  servo_changed_ = false;
  return changed;
}

void Board::send(uint8_t type, const uint8_t* body, uint8_t len) {
  uint8_t p[MAX_PAYLOAD];
  p[0] = PROTOCOL_VERSION;
  p[1] = type;
  put_u16(p + 2, tx_seq_++);
  for (uint8_t i = 0; i < len; ++i) p[HEADER_LEN + i] = body[i];
  put_u16(p + HEADER_LEN + len, crc16(p, HEADER_LEN + len));
  uint8_t out[MAX_ENCODED + 1];
  const uint8_t n = (uint8_t)cobs_encode(p, HEADER_LEN + len + CRC_LEN, out);
  out[n] = 0;
  write_(out, (uint8_t)(n + 1));
}

void Board::fault(uint8_t code, uint16_t detail) {
  uint8_t b[BODY_FAULT] = {code, 0, 0};
  put_u16(b + 1, detail);
  send(MSG_FAULT, b, BODY_FAULT);
}

void Board::reject(uint8_t code, uint16_t detail) {
  ++rx_errors_;
  rx_error_ = true;
  fault(code, code == CODE_BAD_FRAME ? rx_errors_ : detail);
}

void Board::open_all() {
  armed_ = false;
  settle_ = 0;
  for (uint8_t i = 0; i < N_FINGERS; ++i) {
    target_[i] = config_.open_cdeg;
    if (applied_[i] != config_.open_cdeg) servo_changed_ = true;
    applied_[i] = config_.open_cdeg;
  }
}

void Board::trip_watchdog() {
  latched_ = true;
  open_all();
  fault(CODE_WATCHDOG, missed_);
}

}  // namespace gp
