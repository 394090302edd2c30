// graspilc hand firmware for an Arduino Uno: binds the board logic (board.cpp) to the
// serial port, the FSRs, the servos, the sample clock and the AVR hardware watchdog.
#include <avr/interrupt.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "board.h"
#include "pins.h"

namespace {

void write_serial(const uint8_t* data, uint8_t len) { Serial.write(data, len); }

gp::Board board(write_serial, HARD_MIN_CDEG, HARD_MAX_CDEG, DITHER_COUNTS);

// Servo pulses, one finger after the other in a 20 ms frame, timed by Timer1 at
// 0.5 us per count (prescaler 8 at 16 MHz), as the Arduino Servo library does, but with
// exact edges: the compare interrupt fires EARLY_COUNTS before each edge and waits for the
// edge's count with interrupts off, so neither its own latency nor the millis and serial
// interrupts that may delay it lengthen a pulse; the pins are switched by direct port
// writes, the next edge is counted from this one, not from when the interrupt ran.
const uint16_t FRAME_COUNTS = 40000;
const uint16_t EARLY_COUNTS = 40;  // 20 us: longer than any other interrupt of the sketch
// A rise comes about 0.4 us after its edge (the falling pin is written first): one count
// more per pulse centres the widths on pins.h (measured on simavr: tests/test_simavr.py).
const uint16_t RISE_TRIM_COUNTS = 1;
volatile uint16_t pulse_counts[gp::N_FINGERS];
// The board's dither, copied with the positions (inside an atomic block, so not volatile).
// A plain uint16_t array, as the pin map's constant array was: with a volatile byte array
// the compiled ISR made the thumb's pulses 0.2 us longer on average on simavr (0.34 against
// 0.12 us over pins.h, per finger means), and the lti hand behind the chip learned worse.
uint16_t dither_counts[gp::N_FINGERS];
volatile int8_t channel = -1;
uint16_t edge;         // Timer1 count of the next edge
uint16_t frame_start;  // Timer1 count at which the thumb's pulse of this frame rises
volatile uint8_t* servo_port[gp::N_FINGERS];
uint8_t servo_mask[gp::N_FINGERS];
// Frames restart at every sample tick (20, 20 and 16.8 ms in a 56.8 ms period), so a
// command takes effect at the same point of every period, and the dither's sign (+, -, +;
// its width from pins.h or DITHER) restarts with them: the servo's response does not
// depend on a free-running frame phase that differs from grasp to grasp.
const uint16_t SYNC_LEAD_COUNTS = 100;  // 50 us from the tick to the new frame
volatile uint8_t frame_in_tick = 0;
volatile bool sync_pending = false;

void write_servos() {
  const int16_t* cdeg = board.servo_cdeg();
  for (uint8_t i = 0; i < gp::N_FINGERS; ++i) {
    const uint16_t counts = (uint16_t)(2 * cdeg_to_us(i, cdeg[i]) + RISE_TRIM_COUNTS);
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
      pulse_counts[i] = counts;
      dither_counts[i] = board.dither_counts()[i];
    }
  }
}

void start_servo_timer() {
  TCCR1A = 0;
  TCCR1B = _BV(CS11);
  TCNT1 = 0;
  frame_start = 200;
  edge = frame_start;
  OCR1A = edge - EARLY_COUNTS;
  TIFR1 = _BV(OCF1A);
  TIMSK1 |= _BV(OCIE1A);
}

}  // namespace

// At each edge the previous finger's pulse falls and the next one's rises (at the start of
// a frame the little finger's, already low, is written low again so that every rise comes
// the same few cycles after its edge and every pulse is exactly its count long).
ISR(TIMER1_COMPA_vect) {
  const int8_t next = channel + 1;
  const uint8_t prev = channel < 0 ? gp::N_FINGERS - 1 : (uint8_t)channel;
  volatile uint8_t* const fall_port = servo_port[prev];
  const uint8_t fall_mask = (uint8_t)~servo_mask[prev];
  volatile uint8_t* const rise_port = servo_port[next < gp::N_FINGERS ? next : 0];
  const uint8_t rise_mask = next < gp::N_FINGERS ? servo_mask[next] : 0;
  const uint16_t at = edge;
  while ((int16_t)(TCNT1 - at) < 0) {
  }
  *fall_port &= fall_mask;
  *rise_port |= rise_mask;
  if (next < gp::N_FINGERS) {
    channel = next;
    const uint16_t d = dither_counts[next];
    edge = at + ((frame_in_tick & 1) ? pulse_counts[next] - d : pulse_counts[next] + d);
  } else {  // rest of the 20 ms frame (or a new frame now, for a tick that came meanwhile)
    channel = -1;
    if (sync_pending) {
      sync_pending = false;
      frame_in_tick = 0;
      frame_start = at + SYNC_LEAD_COUNTS;
    } else {
      ++frame_in_tick;
      frame_start += FRAME_COUNTS;
    }
    edge = frame_start;
  }
  OCR1A = edge - EARLY_COUNTS;
}

namespace {

// Start a new servo frame now (called at every sample tick, after its command is written).
void sync_frames() {
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    if (channel < 0) {  // between frames: the next one starts now
      frame_in_tick = 0;
      frame_start = TCNT1 + SYNC_LEAD_COUNTS;
      edge = frame_start;
      OCR1A = edge - EARLY_COUNTS;
    } else {  // pulses in flight: the ISR starts the new frame after the last one
      sync_pending = true;
    }
  }
}

}  // namespace

// A watchdog reset leaves the watchdog running with its shortest timeout; stop it before
// the C runtime starts, or the board resets forever (avr-libc FAQ, <avr/wdt.h>). The reset
// cause is kept (in .noinit, which the runtime does not clear) to tell the host.
uint8_t reset_cause __attribute__((section(".noinit")));
void wdt_off_at_boot() __attribute__((naked, used, section(".init3")));
void wdt_off_at_boot() {
  reset_cause = MCUSR;
  MCUSR = 0;
  wdt_disable();
}

void setup() {
  for (uint8_t i = 0; i < gp::N_FINGERS; ++i) {
    pinMode(SERVO_PINS[i], OUTPUT);
    digitalWrite(SERVO_PINS[i], LOW);
    servo_port[i] = portOutputRegister(digitalPinToPort(SERVO_PINS[i]));
    servo_mask[i] = digitalPinToBitMask(SERVO_PINS[i]);
  }
  write_servos();
  board.take_servo_change();
  start_servo_timer();
  Serial.begin(BAUD);
  board.restarted(reset_cause);
  wdt_enable(WDTO_250MS);  // loop() takes about 1 ms; 250 ms means the board hangs
}

void loop() {
  wdt_reset();
  while (Serial.available() > 0) board.receive((uint8_t)Serial.read());
  if (board.due(micros())) {
    uint16_t counts[gp::N_FINGERS];
    for (uint8_t i = 0; i < gp::N_FINGERS; ++i) {
      analogRead(FSR_PINS[i]);  // settle the ADC's sample-and-hold after the mux switch
      counts[i] = (uint16_t)analogRead(FSR_PINS[i]);
    }
    board.tick(counts);
    if (board.take_servo_change()) write_servos();
    sync_frames();
  }
  if (board.take_servo_change()) write_servos();
}
