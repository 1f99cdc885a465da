/* Pin map of the omnizen board: Arduino Mega 2560, 3 x L298 channels, 3 x PLG32 motor
 * encoders, 3 x HC-SR04, 6 x Sharp IR, HMC5883L compass. The one place pins are written
 * down; docs/hardware.md shows the same table with wiring notes. Arduino pin numbers.
 * Wheel i is wheel i of configs/robot.toml (alpha = 0, -120, +120 deg). */
#ifndef OMNIZEN_PINS_H
#define OMNIZEN_PINS_H

#include <stdint.h>

/* L298: EN (PWM, speed) and IN1/IN2 (direction). Timer 5 drives pins 44-46, leaving
 * timer 0 (millis/micros) alone. */
static const uint8_t MOTOR_PWM_PINS[3] = {44, 45, 46};
static const uint8_t MOTOR_IN1_PINS[3] = {22, 24, 26};
static const uint8_t MOTOR_IN2_PINS[3] = {23, 25, 27};
/* Set bit i when wheel i turns against the reference convention (a positive setpoint must
 * turn the robot clockwise when all three wheels get it, see ARCHITECTURE.md). */
#define MOTOR_INVERT_MASK 0x00

/* Quadrature encoders on port B (PB0..PB5 = pins 53, 52, 51, 50, 10, 11), one pin-change
 * interrupt for all: wheel i channel A on PB(2i), channel B on PB(2i+1); every edge of both
 * channels counts. PB0..PB3 double as the SPI pins, which this board does not use. (Port B is
 * also the only pin-change port that Debian's simavr 1.6 models on the ATmega2560.) */
static const uint8_t ENCODER_A_PINS[3] = {53, 51, 10};
static const uint8_t ENCODER_B_PINS[3] = {52, 50, 11};
#define ENCODER_PORT_PIN PINB
#define ENCODER_PCMSK PCMSK0
#define ENCODER_PCIE PCIE0
#define ENCODER_PCINT_VECTOR PCINT0_vect
#define ENCODER_PORT_MASK 0x3F
#define ENCODER_INVERT_MASK 0x00 /* bit i: wheel i counts down when turning forward */

/* HC-SR04: trigger on any digital pin, echo on an external-interrupt pin (2, 3, 18). */
static const uint8_t SONAR_TRIG_PINS[3] = {30, 32, 34};
static const uint8_t SONAR_ECHO_PINS[3] = {2, 3, 18};

/* Sharp IR rangers, in robot.toml order (0, 60, 120, 180, 240, 300 deg). */
static const uint8_t IR_PINS[6] = {A0, A1, A2, A3, A4, A5};

/* Motor supply sense: a 1:3 divider (20k / 10k) from the battery to A6. */
#define BATTERY_PIN A6
#define BATTERY_DIVIDER 3.0f
#define BATTERY_LOW_MV 10500 /* 3S LiPo / 10 x NiMH under load */
#define BATTERY_PRESENT_MV 2000 /* below this no battery sense is wired: report 0 */

/* HMC5883L on I2C (SDA 20, SCL 21), mounted x forward, y left, z up: an add-on (robot.toml
 * [compass] fitted = "add-on"); the SBU robot has none. Build with -DHAS_COMPASS=1
 * (`make firmware COMPASS=1`) when one is fitted. */
#ifndef HAS_COMPASS
#define HAS_COMPASS 0
#endif
#define COMPASS_I2C_ADDRESS 0x1E

#define STATUS_LED_PIN 13

#endif /* OMNIZEN_PINS_H */
