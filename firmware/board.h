// Board logic of the hand, free of Arduino calls so it also compiles natively for the tests
// (tests/test_firmware.py) and is mirrored line by line by graspilc.hands.emulator.BoardLogic.
#ifndef GRASPILC_BOARD_H
#define GRASPILC_BOARD_H

#include <stdint.h>

#include "protocol.h"

namespace gp {

// Sends one complete frame (delimiter included) to the host.
typedef void (*WriteFn)(const uint8_t* data, uint8_t len);

const uint32_t MIN_PERIOD_US = 10000;    // telemetry (35 bytes) takes 3 ms at 115200 baud
const uint32_t MAX_PERIOD_US = 1000000;

class Board {
 public:
  // boot_dither: each finger's pulse dither at boot (Timer1 counts of 0.5 us; pins.h).
  Board(WriteFn write, int16_t hard_min_cdeg, int16_t hard_max_cdeg,
        const uint8_t boot_dither[N_FINGERS]);

  // Boot state: default configuration and dither, every finger open, disarmed until RESET.
  void begin();
  // Tells the host the board has (re)started, e.g. after its hardware watchdog fired: its
  // configuration and the trial are gone. reset_cause: the AVR's MCUSR at boot.
  void restarted(uint8_t reset_cause);
  // One received byte; a 0x00 completes a frame, which is checked and handled.
  void receive(uint8_t byte);
  // Sample clock: true once per period (and at once after RESET or CONFIGURE).
  bool due(uint32_t now_us);
  // One sample: apply() with the FSR counts just read, then report() them; after RESET
  // the first ticks only hold the hand open (RESET_SETTLE_US) and report nothing.
  void tick(const uint16_t counts[N_FINGERS]);
  // Watchdog, force reflex and range limits: the positions to hold for the next period.
  void apply(const uint16_t counts[N_FINGERS]);
  // Sends the telemetry frame of this tick (FORCE_LIMIT and the reflex mask from these
  // counts) and advances the tick counter.
  void report(const uint16_t counts[N_FINGERS], uint8_t extra_faults = 0);
  // True once after the applied positions changed, so the servos are rewritten.
  bool take_servo_change();

  const int16_t* servo_cdeg() const { return applied_; }
  // The pulse dither of each finger (Timer1 counts of 0.5 us): +, -, + on a tick's frames.
  const uint8_t* dither_counts() const { return dither_; }
  const Config& config() const { return config_; }
  bool armed() const { return armed_; }
  bool latched() const { return latched_; }
  bool settling() const { return settle_ > 0; }
  uint32_t tick_count() const { return tick_; }

 private:
  void process();
  void dispatch(uint8_t type, uint16_t seq, const uint8_t* body);
  void configure(const uint8_t* body);
  void send(uint8_t type, const uint8_t* body, uint8_t len);
  void fault(uint8_t code, uint16_t detail);
  void reject(uint8_t code, uint16_t detail);
  void open_all();
  void trip_watchdog();

  WriteFn write_;
  const int16_t hard_min_;
  const int16_t hard_max_;
  uint8_t boot_dither_[N_FINGERS];
  uint8_t dither_[N_FINGERS];
  Config config_;
  uint8_t rx_[MAX_ENCODED];
  uint8_t rx_len_;
  bool rx_overflow_;
  uint16_t rx_errors_;  // damaged or refused frames since boot (FAULT detail)
  bool rx_error_;       // one since the last telemetry (LOST_FRAMES bit)
  uint16_t tx_seq_;
  uint16_t ack_seq_;  // last COMMAND or RESET accepted
  bool fresh_;        // a new COMMAND or RESET arrived since the last tick
  bool armed_;
  bool latched_;
  bool servo_changed_;
  uint16_t missed_;
  uint32_t tick_;
  uint32_t next_us_;
  bool tick_now_;
  uint8_t settle_;  // silent ticks left before tick 0 of a trial
  int16_t target_[N_FINGERS];
  int16_t applied_[N_FINGERS];
};

}  // namespace gp

#endif
