/* omnizen firmware for the Arduino Mega 2560 of the SBU three-wheeled omni robot.
 *
 * Speaks the omnizen serial protocol (docs/protocol.md) on the USB serial port: answers the
 * handshake, runs a PI speed loop per wheel on the SETPOINTs it receives, streams encoder
 * counts, sonar, IR, compass and status frames, and stops the motors when no SETPOINT came
 * for OMZ_WATCHDOG_MS (250 ms) or a STOP arrives.
 *
 * Builds from the Arduino IDE (board "Arduino Mega or Mega 2560") and with
 * drivers/firmware/Makefile (plain avr-gcc against the Arduino core sources).
 * omnizen_proto.h and omnizen_config.h are generated: python -m omnizen.drivers.codegen.
 */
#include <Wire.h>
#include <math.h>
#include <util/atomic.h>

#include "omnizen_config.h"
#include "omnizen_link.h"
#include "omnizen_pins.h"
#include "omnizen_proto.h"

#ifndef OMZ_FIRMWARE_BUILD
#define OMZ_FIRMWARE_BUILD 0UL /* the Makefile passes the git commit */
#endif

/* ---------------------------------------------------------------- tuning */
static const float KFF = 255.0f / OMZ_MAX_WHEEL_SPEED; /* PWM per rad/s: full duty at max speed */
static const float KP = 6.0f;                          /* PWM per rad/s of speed error */
static const float KI = 60.0f;                         /* PWM per rad of accumulated error */
static const float RAD_PER_COUNT = 6.2831853f / OMZ_COUNTS_PER_WHEEL_REV;
static const uint8_t SPEED_WINDOW = 4;   /* speed = count change over this many control periods */
static const int16_t STALL_PWM = 200;    /* a wheel driven at least this hard... */
static const float STALL_SPEED = 0.5f;   /* ...turning slower than this (rad/s)... */
static const uint16_t STALL_MS = 500;    /* ...for this long is stalled: its motor is cut */
static const uint16_t COMPASS_RETRY_MS = 1000;

/* ---------------------------------------------------------------- state */
static omz_rx_t rx;
static uint8_t tx_seq = 0;
static bool streaming = false;   /* a host said HELLO: send sensor frames */
static bool driving = false;     /* a SETPOINT is in force */
static uint32_t last_setpoint_ms = 0;
static uint16_t faults = 0;
static bool status_due_now = false;
static uint8_t reset_cause = 0;
static uint16_t loop_max_us = 0;

static float setpoint[3];        /* rad/s */
static float integ[3];           /* PI integrator, PWM */
static float wheel_speed[3];     /* measured, rad/s */
static uint16_t stall_ms[3];
static uint8_t stall_mask = 0;
static int32_t speed_hist[SPEED_WINDOW + 1][3];
static uint8_t speed_hist_i = 0;

static volatile int32_t enc_counts[3];
static volatile uint8_t enc_prev = 0;

static volatile uint32_t echo_rise[3];
static volatile uint32_t echo_fall[3];
static volatile uint8_t echo_state[3]; /* 0 idle, 1 pinged, 2 echo high, 3 echo done */
static uint16_t sonar_mm[3];
static uint8_t sonar_current = 0;

static bool compass_ok = false;
static uint32_t compass_retry_ms = 0;

static uint32_t next_control_ms, next_encoders_ms, next_ir_ms, next_status_ms, next_compass_ms, next_sonar_ms;

/* MCUSR survives into main only if read before the C runtime clears nothing else: the avr-libc
 * recipe copies it in .init3 (the Mega bootloader may have cleared it already: then 0). */
uint8_t mcusr_mirror __attribute__((section(".noinit")));
void read_mcusr(void) __attribute__((naked)) __attribute__((used)) __attribute__((section(".init3")));
void read_mcusr(void) {
    mcusr_mirror = MCUSR;
    MCUSR = 0;
}

/* ---------------------------------------------------------------- encoders */
/* (previous state << 2 | new state), state = A << 1 | B: +1 forward, -1 back, 0 none/invalid */
static const int8_t QUAD[16] = {0, 1, -1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 0, -1, 1, 0};

ISR(ENCODER_PCINT_VECTOR) {
    uint8_t now = ENCODER_PORT_PIN;
    uint8_t prev = enc_prev;
    for (uint8_t i = 0; i < 3; ++i) {
        uint8_t p = (uint8_t)((((prev >> (2 * i)) & 1) << 1) | ((prev >> (2 * i + 1)) & 1));
        uint8_t c = (uint8_t)((((now >> (2 * i)) & 1) << 1) | ((now >> (2 * i + 1)) & 1));
        int8_t d = QUAD[(p << 2) | c];
        enc_counts[i] += (ENCODER_INVERT_MASK >> i & 1) ? -d : d;
    }
    enc_prev = now;
}

static void read_counts(int32_t out[3]) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        for (uint8_t i = 0; i < 3; ++i) out[i] = enc_counts[i];
    }
}

/* ---------------------------------------------------------------- motors */
static void set_motor(uint8_t i, int16_t pwm) {
    if (MOTOR_INVERT_MASK >> i & 1) pwm = (int16_t)-pwm;
    digitalWrite(MOTOR_IN1_PINS[i], pwm > 0 ? HIGH : LOW);
    digitalWrite(MOTOR_IN2_PINS[i], pwm < 0 ? HIGH : LOW);
    analogWrite(MOTOR_PWM_PINS[i], pwm >= 0 ? pwm : -pwm);
}

static void motors_off(void) {
    for (uint8_t i = 0; i < 3; ++i) {
        setpoint[i] = 0.0f;
        integ[i] = 0.0f;
        stall_ms[i] = 0;
        set_motor(i, 0);
    }
    stall_mask = 0;
    driving = false;
}

static void set_fault(uint16_t bit, bool on) {
    uint16_t old = faults;
    faults = on ? (uint16_t)(faults | bit) : (uint16_t)(faults & ~bit);
    if (faults != old) status_due_now = true;
}

static void control_step(void) {
    const float dt = OMZ_CONTROL_PERIOD_MS * 1e-3f;
    int32_t c[3];
    read_counts(c);
    uint8_t oldest = (uint8_t)((speed_hist_i + 1) % (SPEED_WINDOW + 1));
    for (uint8_t i = 0; i < 3; ++i) {
        speed_hist[speed_hist_i][i] = c[i];
        wheel_speed[i] = (float)(c[i] - speed_hist[oldest][i]) * RAD_PER_COUNT / (SPEED_WINDOW * dt);
    }
    speed_hist_i = oldest;
    for (uint8_t i = 0; i < 3; ++i) {
        if (setpoint[i] == 0.0f || (stall_mask >> i & 1)) {
            integ[i] = 0.0f;
            set_motor(i, 0);
            continue;
        }
        float e = setpoint[i] - wheel_speed[i];
        float u = KFF * setpoint[i] + KP * e + integ[i];
        if (u > 255.0f) {
            u = 255.0f;
        } else if (u < -255.0f) {
            u = -255.0f;
        } else {
            integ[i] += KI * e * dt; /* integrate only while not saturated (anti-windup) */
        }
        if (fabsf(u) >= STALL_PWM && fabsf(wheel_speed[i]) < STALL_SPEED) {
            stall_ms[i] = (uint16_t)(stall_ms[i] + OMZ_CONTROL_PERIOD_MS);
            if (stall_ms[i] >= STALL_MS) {
                stall_mask |= (uint8_t)(1 << i);
                set_fault(OMZ_FAULT_STALL, true);
                set_motor(i, 0);
                continue;
            }
        } else {
            stall_ms[i] = 0;
        }
        set_motor(i, (int16_t)u);
    }
}

/* ---------------------------------------------------------------- frames out */
static void send_frame(uint8_t id, const uint8_t *payload, uint8_t n) {
    uint8_t wire[OMZ_WIRE_MAX];
    uint8_t m = omz_build_frame(id, tx_seq++, payload, n, wire);
    Serial.write(wire, m);
}

static void send_hello_ack(void) {
    omz_hello_ack_t m;
    m.protocol_version = OMZ_PROTOCOL_VERSION;
    m.firmware_build = OMZ_FIRMWARE_BUILD;
    m.layout_hash = OMZ_LAYOUT_HASH;
    m.geometry_hash = OMZ_GEOMETRY_HASH;
    m.wheels = OMZ_COUNT_WHEELS;
    m.sonars = OMZ_COUNT_SONAR;
    m.irs = OMZ_COUNT_IR;
    m.reset_cause = reset_cause;
    uint8_t buf[OMZ_SIZE_HELLO_ACK];
    omz_pack_hello_ack(&m, buf);
    send_frame(OMZ_MSG_HELLO_ACK, buf, sizeof buf);
}

static void send_encoders(void) {
    omz_encoders_t m;
    m.time_us = micros();
    read_counts(m.counts);
    uint8_t buf[OMZ_SIZE_ENCODERS];
    omz_pack_encoders(&m, buf);
    send_frame(OMZ_MSG_ENCODERS, buf, sizeof buf);
}

static void send_sonar(void) {
    omz_sonar_t m;
    m.time_us = micros();
    for (uint8_t i = 0; i < OMZ_COUNT_SONAR; ++i) m.range_mm[i] = sonar_mm[i];
    uint8_t buf[OMZ_SIZE_SONAR];
    omz_pack_sonar(&m, buf);
    send_frame(OMZ_MSG_SONAR, buf, sizeof buf);
}

static void send_ir(void) {
    omz_ir_t m;
    for (uint8_t i = 0; i < OMZ_COUNT_IR; ++i) m.adc[i] = (uint16_t)analogRead(IR_PINS[i]);
    m.time_us = micros();
    uint8_t buf[OMZ_SIZE_IR];
    omz_pack_ir(&m, buf);
    send_frame(OMZ_MSG_IR, buf, sizeof buf);
}

static uint16_t battery_mv(void) {
    float mv = analogRead(BATTERY_PIN) * (5000.0f / 1023.0f) * BATTERY_DIVIDER;
    return mv < BATTERY_PRESENT_MV ? 0 : (uint16_t)mv;
}

static void send_status(void) {
    omz_status_t m;
    m.battery_mv = battery_mv();
    set_fault(OMZ_FAULT_LOW_BATTERY, m.battery_mv != 0 && m.battery_mv < BATTERY_LOW_MV);
    m.time_us = micros();
    m.faults = faults;
    m.stall_mask = stall_mask;
    m.rx_frames = rx.frames;
    m.rx_crc_errors = rx.crc_errors;
    m.rx_bad_frames = rx.bad_frames;
    m.loop_max_us = loop_max_us;
    loop_max_us = 0;
    uint8_t buf[OMZ_SIZE_STATUS];
    omz_pack_status(&m, buf);
    send_frame(OMZ_MSG_STATUS, buf, sizeof buf);
    status_due_now = false;
}

/* ---------------------------------------------------------------- compass (HMC5883L) */
static bool compass_write(uint8_t reg, uint8_t value) {
    Wire.beginTransmission(COMPASS_I2C_ADDRESS);
    Wire.write(reg);
    Wire.write(value);
    return Wire.endTransmission() == 0;
}

static void compass_init(void) {
#if HAS_COMPASS
    compass_ok = compass_write(0x00, 0x70)     /* 8 samples averaged, 15 Hz */
                 && compass_write(0x01, 0x20)  /* gain: ±1.3 Ga */
                 && compass_write(0x02, 0x00); /* continuous measurement */
#endif
    set_fault(OMZ_FAULT_COMPASS_MISSING, HAS_COMPASS && !compass_ok);
}

static void send_compass(void) {
    Wire.beginTransmission(COMPASS_I2C_ADDRESS);
    Wire.write(0x03);
    if (Wire.endTransmission() != 0 || Wire.requestFrom((uint8_t)COMPASS_I2C_ADDRESS, (uint8_t)6) != 6) {
        compass_ok = false;
        set_fault(OMZ_FAULT_COMPASS_MISSING, true);
        return;
    }
    int16_t v[3]; /* register order: X, Z, Y */
    for (uint8_t i = 0; i < 3; ++i) {
        uint8_t hi = (uint8_t)Wire.read();
        v[i] = (int16_t)((hi << 8) | (uint8_t)Wire.read());
    }
    /* x forward, y left: facing east (yaw 0) the field points along +y, facing north along +x */
    float yaw = atan2f((float)v[0], (float)v[2]);
    omz_compass_t m;
    m.time_us = micros();
    m.heading = (int16_t)lroundf(yaw / OMZ_SCALE_COMPASS_HEADING);
    uint8_t buf[OMZ_SIZE_COMPASS];
    omz_pack_compass(&m, buf);
    send_frame(OMZ_MSG_COMPASS, buf, sizeof buf);
}

/* ---------------------------------------------------------------- sonar */
static void echo_edge(uint8_t i) {
    uint32_t t = micros();
    if (digitalRead(SONAR_ECHO_PINS[i]) == HIGH) {
        if (echo_state[i] == 1) {
            echo_rise[i] = t;
            echo_state[i] = 2;
        }
    } else if (echo_state[i] == 2) {
        echo_fall[i] = t;
        echo_state[i] = 3;
    }
}
static void echo0(void) { echo_edge(0); }
static void echo1(void) { echo_edge(1); }
static void echo2(void) { echo_edge(2); }

/* One slot per sonar: finish the previous one's measurement, then ping the next. */
static void sonar_slot(void) {
    uint8_t i = sonar_current;
    uint16_t mm = OMZ_SONAR_NO_ECHO;
    uint8_t state;
    uint32_t width = 0;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        state = echo_state[i];
        if (state == 3) width = echo_fall[i] - echo_rise[i];
        echo_state[i] = 0;
    }
    if (state == 3 && width <= OMZ_SONAR_ECHO_TIMEOUT_US) {
        mm = (uint16_t)(width * OMZ_SPEED_OF_SOUND_MM_PER_US * 0.5f);
    }
    sonar_mm[i] = mm;
    if (i == OMZ_COUNT_SONAR - 1 && streaming) send_sonar();
    sonar_current = (uint8_t)((i + 1) % OMZ_COUNT_SONAR);
    uint8_t next = sonar_current;
    echo_state[next] = 1;
    digitalWrite(SONAR_TRIG_PINS[next], HIGH);
    delayMicroseconds(10);
    digitalWrite(SONAR_TRIG_PINS[next], LOW);
}

/* ---------------------------------------------------------------- frames in */
static void handle_frame(void) {
    const uint8_t id = rx.frame[0];
    const uint8_t *p = rx.frame + OMZ_HEADER_SIZE;
    const uint8_t n = (uint8_t)(rx.frame_len - OMZ_HEADER_SIZE);
    switch (id) {
    case OMZ_MSG_HELLO:
        if (n != OMZ_SIZE_HELLO) break;
        streaming = true;
        set_fault(OMZ_FAULT_BROWNOUT | OMZ_FAULT_RX_OVERFLOW, false); /* latched until a HELLO */
        send_hello_ack();
        status_due_now = true;
        return;
    case OMZ_MSG_SETPOINT: {
        if (n != OMZ_SIZE_SETPOINT) break;
        if (!streaming) return; /* no motion before the host checked our geometry hash */
        omz_setpoint_t m;
        omz_unpack_setpoint(&m, p);
        for (uint8_t i = 0; i < 3; ++i) {
            float w = m.wheel_speed[i] * OMZ_SCALE_SETPOINT_WHEEL_SPEED;
            if (w > OMZ_MAX_WHEEL_SPEED) w = OMZ_MAX_WHEEL_SPEED;
            if (w < -OMZ_MAX_WHEEL_SPEED) w = -OMZ_MAX_WHEEL_SPEED;
            if (w == 0.0f || (setpoint[i] > 0) != (w > 0)) {
                stall_mask &= (uint8_t)~(1 << i); /* a new direction or a stop re-arms a stalled wheel */
                stall_ms[i] = 0;
            }
            setpoint[i] = w;
        }
        if (stall_mask == 0) set_fault(OMZ_FAULT_STALL, false);
        driving = true;
        last_setpoint_ms = millis();
        set_fault(OMZ_FAULT_WATCHDOG | OMZ_FAULT_STOPPED, false);
        return;
    }
    case OMZ_MSG_STOP:
        if (n != OMZ_SIZE_STOP) break;
        motors_off();
        set_fault(OMZ_FAULT_STALL, false);
        set_fault(OMZ_FAULT_STOPPED, true);
        return;
    case OMZ_MSG_PING: {
        if (n != OMZ_SIZE_PING) break;
        omz_ping_t ping;
        omz_unpack_ping(&ping, p);
        omz_pong_t m;
        m.token = ping.token;
        m.time_us = micros();
        uint8_t buf[OMZ_SIZE_PONG];
        omz_pack_pong(&m, buf);
        send_frame(OMZ_MSG_PONG, buf, sizeof buf);
        return;
    }
    default:
        break;
    }
    rx.bad_frames++; /* unknown id or wrong payload size */
}

static void poll_serial(void) {
    int avail = Serial.available();
    if (avail >= SERIAL_RX_BUFFER_SIZE - 1) set_fault(OMZ_FAULT_RX_OVERFLOW, true);
    while (avail-- > 0) {
        if (omz_rx_byte(&rx, (uint8_t)Serial.read())) handle_frame();
    }
}

/* ---------------------------------------------------------------- main */
static bool due(uint32_t now, uint32_t *next, uint16_t period) {
    if ((int32_t)(now - *next) < 0) return false;
    *next += period;
    if ((int32_t)(now - *next) >= 0) *next = now + period; /* fell behind: skip, don't burst */
    return true;
}

void setup() {
    if (mcusr_mirror & _BV(PORF)) reset_cause |= OMZ_RESET_POWER_ON;
    if (mcusr_mirror & _BV(EXTRF)) reset_cause |= OMZ_RESET_EXTERNAL;
    if (mcusr_mirror & _BV(BORF)) reset_cause |= OMZ_RESET_BROWNOUT;
    if (mcusr_mirror & _BV(WDRF)) reset_cause |= OMZ_RESET_WATCHDOG;
    if (reset_cause & OMZ_RESET_BROWNOUT) faults |= OMZ_FAULT_BROWNOUT;

    for (uint8_t i = 0; i < 3; ++i) {
        pinMode(MOTOR_IN1_PINS[i], OUTPUT);
        pinMode(MOTOR_IN2_PINS[i], OUTPUT);
        pinMode(MOTOR_PWM_PINS[i], OUTPUT);
        pinMode(ENCODER_A_PINS[i], INPUT_PULLUP);
        pinMode(ENCODER_B_PINS[i], INPUT_PULLUP);
        pinMode(SONAR_TRIG_PINS[i], OUTPUT);
        digitalWrite(SONAR_TRIG_PINS[i], LOW);
        pinMode(SONAR_ECHO_PINS[i], INPUT);
    }
    motors_off();
    pinMode(STATUS_LED_PIN, OUTPUT);

    enc_prev = ENCODER_PORT_PIN;
    ENCODER_PCMSK |= ENCODER_PORT_MASK;
    PCICR |= _BV(ENCODER_PCIE);
    attachInterrupt(digitalPinToInterrupt(SONAR_ECHO_PINS[0]), echo0, CHANGE);
    attachInterrupt(digitalPinToInterrupt(SONAR_ECHO_PINS[1]), echo1, CHANGE);
    attachInterrupt(digitalPinToInterrupt(SONAR_ECHO_PINS[2]), echo2, CHANGE);

    Serial.begin(OMZ_DEFAULT_BAUD);
#if HAS_COMPASS
    Wire.begin();
    Wire.setClock(400000);
    Wire.setWireTimeout(3000, true);
    compass_init();
#endif
    uint32_t now = millis();
    next_control_ms = next_encoders_ms = next_ir_ms = next_status_ms = next_compass_ms = next_sonar_ms = now;
}

void loop() {
    uint32_t start_us = micros();
    poll_serial();
    uint32_t now = millis();

    if (driving && now - last_setpoint_ms > OMZ_WATCHDOG_MS) {
        motors_off(); /* the host went quiet: stop at once, say so */
        set_fault(OMZ_FAULT_WATCHDOG, true);
    }
    if (due(now, &next_control_ms, OMZ_CONTROL_PERIOD_MS)) control_step();
    if (due(now, &next_sonar_ms, OMZ_SONAR_SLOT_MS)) sonar_slot();
    if (streaming) {
        if (due(now, &next_encoders_ms, OMZ_ENCODER_PERIOD_MS)) send_encoders();
        if (due(now, &next_ir_ms, OMZ_IR_PERIOD_MS)) send_ir();
#if HAS_COMPASS
        if (due(now, &next_compass_ms, OMZ_COMPASS_PERIOD_MS)) {
            if (compass_ok) {
                send_compass();
            } else if (now - compass_retry_ms >= COMPASS_RETRY_MS) {
                compass_retry_ms = now;
                compass_init();
            }
        }
#endif
        if (status_due_now || due(now, &next_status_ms, OMZ_STATUS_PERIOD_MS)) send_status();
    }
    static bool led = false;
    if (led != driving) {
        led = driving;
        digitalWrite(STATUS_LED_PIN, led ? HIGH : LOW);
    }

    uint32_t took = micros() - start_us;
    if (took > loop_max_us) loop_max_us = (uint16_t)(took > 0xFFFF ? 0xFFFF : took);
}
