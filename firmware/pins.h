// Pin map and servo calibration of the IFRH on an Arduino Uno (ATmega328P).
// Finger order everywhere: thumb, index, middle, ring, little (graspilc.hands.base.FINGERS).
// The wiring table is in firmware/README.md; keep both in step.
#ifndef GRASPILC_PINS_H
#define GRASPILC_PINS_H

#include <stdint.h>

#include "protocol.h"

// Servo signal pins (any digital pin: the pulses are timed by Timer1, not by PWM hardware).
const uint8_t SERVO_PINS[gp::N_FINGERS] = {3, 5, 6, 9, 10};
// FSR divider outputs: FSR from 5 V to the pin, 10 kOhm from the pin to ground.
const uint8_t FSR_PINS[gp::N_FINGERS] = {A0, A1, A2, A3, A4};

// Pulse widths at 0 and 180 degrees (microseconds), per finger; the thumb's 55 g servo
// and the 9 g micro servos share the hobby-servo default until calibrated.
const uint16_t SERVO_MIN_US[gp::N_FINGERS] = {544, 544, 544, 544, 544};
const uint16_t SERVO_MAX_US[gp::N_FINGERS] = {2400, 2400, 2400, 2400, 2400};

// Pulse dither per finger at boot (Timer1 counts of 0.5 us; the host may change it with
// DITHER until the next boot): the servo frames of a sample period add +, -, + this to
// every pulse. At the servo's dead band (5 us for the thumb's
// MG995-class servo, 10 us for the SG90s) every frame moves the servo whatever the command
// does, so its set point follows the command's average instead of sticking up to a dead
// band away from it; at half the dead band a small command step can leave it stuck.
const uint8_t DITHER_COUNTS[gp::N_FINGERS] = {10, 20, 20, 20, 20};

// Hard servo range (centidegrees): CONFIGURE may narrow it, never widen it.
const int16_t HARD_MIN_CDEG = 0;
const int16_t HARD_MAX_CDEG = 18000;

const uint32_t BAUD = 115200;

// Pulse width for a position, rounded to the nearest microsecond.
inline uint16_t cdeg_to_us(uint8_t finger, int16_t cdeg) {
  const int32_t span = (int32_t)SERVO_MAX_US[finger] - SERVO_MIN_US[finger];
  return (uint16_t)(SERVO_MIN_US[finger] + ((int32_t)cdeg * span + 9000) / 18000);
}

#endif
