/* omz_simavr: run the omnizen firmware ELF on simavr's ATmega2560, in real time, with
 *   - UART0 bridged to a pseudo-terminal (simavr's uart_pty part), whose path is printed as
 *     "omz_simavr: pty /dev/pts/N" on stdout, so the Python driver can open it;
 *   - three DC motors with quadrature encoders: the L298 inputs and PWM duty the firmware
 *     drives are read back, a first-order motor turns, and Gray-code edges are fed to the
 *     encoder pins (so the PI loop closes through the simulated wheels);
 *   - three HC-SR04s answering each trigger pulse with an echo of the configured range
 *     (with --trigger-log PATH, each trigger is written there as "sonar_index time_us", the
 *     simulated time since reset, so a test can observe the firmware's ping schedule);
 *   - fixed voltages on the IR and battery-sense ADC inputs.
 *
 * Pin/port mapping below must follow drivers/firmware/omnizen_fw/omnizen_pins.h (Arduino pin
 * numbers there, AVR ports here; see the Mega variant's pins_arduino.h).
 *
 * usage: omz_simavr FIRMWARE.elf [--counts-per-rev N] [--full-speed RAD_S] [--tau S]
 *                   [--sonar-mm A,B,C] [--ir-mv A,B,C,D,E,F] [--battery-mv N]
 *                   [--trigger-log PATH]
 * Stops on SIGINT/SIGTERM, or when the firmware crashes (exit code 2). */
#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_ioport.h>
#include <sim_avr.h>
#include <sim_cycle_timers.h>
#include <sim_elf.h>
#include <sim_irq.h>
#include <sim_time.h>
#include <uart_pty.h>

#define NUM_WHEELS 3
#define NUM_SONAR 3
#define NUM_IR 6
#define ENCODER_TICK_US 40 /* at most one encoder edge per wheel per tick: 25k edges/s */
#define MOTOR_TICK_US 1000

/* ATmega2560 data-space addresses of the registers the motor model reads. */
#define REG_PORTA 0x22
#define REG_PORTL 0x10B
#define REG_TCCR5A 0x120
#define REG_OCR5AL 0x128
#define REG_OCR5BL 0x12A
#define REG_OCR5CL 0x12C

/* wheel i: IN1/IN2 on PA(2i)/PA(2i+1) (pins 22..27); EN on pins 44, 45, 46 = PL5/OC5C,
 * PL4/OC5B, PL3/OC5A; encoder A/B on PB(2i)/PB(2i+1) (pins 53, 52, 51, 50, 10, 11). */
static const uint8_t PWM_PORTL_BIT[NUM_WHEELS] = {5, 4, 3};
static const uint16_t PWM_OCR[NUM_WHEELS] = {REG_OCR5CL, REG_OCR5BL, REG_OCR5AL};
static const uint8_t PWM_COM1_BIT[NUM_WHEELS] = {3, 5, 7}; /* COM5C1, COM5B1, COM5A1 in TCCR5A */
/* sonar i: trigger on pins 30, 32, 34 = PC7, PC5, PC3; echo on pins 2, 3, 18 = PE4, PE5, PD3. */
static const uint8_t TRIG_BIT[NUM_SONAR] = {7, 5, 3};
static const char ECHO_PORT[NUM_SONAR] = {'E', 'E', 'D'};
static const uint8_t ECHO_BIT[NUM_SONAR] = {4, 5, 3};

static avr_t *avr;
static uart_pty_t uart_pty;
static volatile sig_atomic_t stop_requested = 0;

static double counts_per_rev = 1296.0;
static double full_speed = 17.0; /* rad/s at full duty: a bit below the firmware's feedforward */
static double tau = 0.05;
static double sonar_mm[NUM_SONAR] = {1000, 1500, 2000};
static double ir_mv[NUM_IR] = {1500, 1200, 1000, 800, 600, 500};
static double battery_mv = 12000;
static int debug = 0; /* OMZ_SIMAVR_DEBUG=1: print the motor model twice a second */
static FILE *trigger_log = NULL;

static double wheel_speed[NUM_WHEELS];
static double wheel_angle[NUM_WHEELS];
static long encoder_pos[NUM_WHEELS]; /* edges emitted so far */
static avr_irq_t *enc_irq[NUM_WHEELS][2];
static avr_irq_t *echo_irq[NUM_SONAR];
static const uint8_t GRAY[4] = {0, 1, 3, 2}; /* A<<1|B along the forward direction */

static void on_signal(int sig) {
    (void)sig;
    stop_requested = 1;
}

static double duty(int i) {
    uint8_t *d = avr->data;
    uint8_t in1 = d[REG_PORTA] >> (2 * i) & 1, in2 = d[REG_PORTA] >> (2 * i + 1) & 1;
    double mag;
    if (d[REG_TCCR5A] >> PWM_COM1_BIT[i] & 1) {
        mag = d[PWM_OCR[i]] / 255.0;
    } else {
        mag = d[REG_PORTL] >> PWM_PORTL_BIT[i] & 1;
    }
    return in1 == in2 ? 0.0 : (in1 ? mag : -mag);
}

static avr_cycle_count_t motor_tick(avr_t *a, avr_cycle_count_t when, void *param) {
    (void)param;
    double dt = MOTOR_TICK_US * 1e-6;
    double k = 1.0 - exp(-dt / tau);
    for (int i = 0; i < NUM_WHEELS; ++i) {
        wheel_speed[i] += (duty(i) * full_speed - wheel_speed[i]) * k;
        wheel_angle[i] += wheel_speed[i] * dt;
    }
    static unsigned ticks = 0;
    if (debug && ++ticks % 500 == 0) {
        fprintf(stderr, "omz_simavr: t=%.2f duty %.2f %.2f %.2f speed %.2f %.2f %.2f edges %ld %ld %ld TCCR5A=%02x\n",
                (double)a->cycle / a->frequency, duty(0), duty(1), duty(2), wheel_speed[0], wheel_speed[1],
                wheel_speed[2], encoder_pos[0], encoder_pos[1], encoder_pos[2], a->data[REG_TCCR5A]);
    }
    return when + avr_usec_to_cycles(a, MOTOR_TICK_US);
}

/* The encoder drives its lines: declare them as externally driven, or simavr's model of the
 * internal pull-ups would force them high on every write to PORTB (the status LED is PB7). */
static uint8_t encoder_lines = 0;

static void set_encoder_pins(int i) {
    uint8_t s = GRAY[((encoder_pos[i] % 4) + 4) % 4];
    encoder_lines = (uint8_t)((encoder_lines & ~(3u << (2 * i))) | ((s >> 1 & 1) << (2 * i)) | ((s & 1) << (2 * i + 1)));
    avr_ioport_external_t ext = {.name = 'B', .mask = 0x3F, .value = encoder_lines};
    avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('B'), &ext);
    avr_raise_irq(enc_irq[i][0], s >> 1 & 1);
    avr_raise_irq(enc_irq[i][1], s & 1);
}

static avr_cycle_count_t encoder_tick(avr_t *a, avr_cycle_count_t when, void *param) {
    (void)param;
    for (int i = 0; i < NUM_WHEELS; ++i) {
        long target = (long)floor(wheel_angle[i] * counts_per_rev / (2.0 * M_PI));
        if (target != encoder_pos[i]) {
            encoder_pos[i] += target > encoder_pos[i] ? 1 : -1;
            set_encoder_pins(i);
        }
    }
    return when + avr_usec_to_cycles(a, ENCODER_TICK_US);
}

/* HC-SR04: ~200 µs after the trigger falls the echo line rises, and stays high for the
 * round trip of sound to the target. */
static avr_cycle_count_t echo_fall(avr_t *a, avr_cycle_count_t when, void *param) {
    (void)a;
    (void)when;
    avr_raise_irq(echo_irq[(intptr_t)param], 0);
    return 0;
}

static avr_cycle_count_t echo_rise(avr_t *a, avr_cycle_count_t when, void *param) {
    (void)when;
    intptr_t i = (intptr_t)param;
    avr_raise_irq(echo_irq[i], 1);
    uint32_t width_us = (uint32_t)(2.0 * sonar_mm[i] / 0.343);
    avr_cycle_timer_register_usec(a, width_us, echo_fall, param);
    return 0;
}

static void on_trigger(avr_irq_t *irq, uint32_t value, void *param) {
    if (irq->value && !value) { /* falling edge ends the 10 µs trigger pulse */
        if (trigger_log) {
            fprintf(trigger_log, "%d %llu\n", (int)(intptr_t)param,
                    (unsigned long long)avr_cycles_to_usec(avr, avr->cycle));
            fflush(trigger_log);
        }
        avr_cycle_timer_register_usec(avr, 200, echo_rise, param);
    }
}

static int parse_list(const char *text, double *out, int n) {
    char *copy = strdup(text), *save = NULL;
    int k = 0;
    for (char *tok = strtok_r(copy, ",", &save); tok && k < n; tok = strtok_r(NULL, ",", &save)) {
        out[k++] = atof(tok);
    }
    free(copy);
    return k == n ? 0 : -1;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s FIRMWARE.elf [options]\n", argv[0]);
        return 1;
    }
    for (int i = 2; i + 1 < argc; i += 2) {
        const char *opt = argv[i], *val = argv[i + 1];
        int bad = 0;
        if (!strcmp(opt, "--counts-per-rev")) counts_per_rev = atof(val);
        else if (!strcmp(opt, "--full-speed")) full_speed = atof(val);
        else if (!strcmp(opt, "--tau")) tau = atof(val);
        else if (!strcmp(opt, "--battery-mv")) battery_mv = atof(val);
        else if (!strcmp(opt, "--sonar-mm")) bad = parse_list(val, sonar_mm, NUM_SONAR);
        else if (!strcmp(opt, "--ir-mv")) bad = parse_list(val, ir_mv, NUM_IR);
        else if (!strcmp(opt, "--trigger-log")) bad = (trigger_log = fopen(val, "w")) == NULL;
        else bad = 1;
        if (bad) {
            fprintf(stderr, "omz_simavr: bad option %s %s\n", opt, val);
            return 1;
        }
    }

    debug = getenv("OMZ_SIMAVR_DEBUG") != NULL;
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "omz_simavr: cannot read %s\n", argv[1]);
        return 1;
    }
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr) {
        fprintf(stderr, "omz_simavr: simavr has no atmega2560\n");
        return 1;
    }
    avr_init(avr);
    fw.frequency = 16000000;
    avr_load_firmware(avr, &fw);
    avr->frequency = 16000000;
    avr->vcc = avr->avcc = avr->aref = 5000;

    uart_pty_init(avr, &uart_pty);
    uart_pty_connect(&uart_pty, '0');

    for (int i = 0; i < NUM_WHEELS; ++i) {
        for (int ch = 0; ch < 2; ++ch) {
            enc_irq[i][ch] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 2 * i + ch);
        }
        set_encoder_pins(i);
    }
    for (int i = 0; i < NUM_SONAR; ++i) {
        echo_irq[i] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(ECHO_PORT[i]), ECHO_BIT[i]);
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), TRIG_BIT[i]), on_trigger,
                                (void *)(intptr_t)i);
    }
    for (int i = 0; i < NUM_IR; ++i) {
        avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + i), (uint32_t)ir_mv[i]);
    }
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC6), (uint32_t)(battery_mv / 3.0));
    avr_cycle_timer_register_usec(avr, MOTOR_TICK_US, motor_tick, NULL);
    avr_cycle_timer_register_usec(avr, ENCODER_TICK_US, encoder_tick, NULL);

    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    printf("omz_simavr: pty %s\n", uart_pty.pty.slavename);
    fflush(stdout);

    /* Real time: never let simulated time run ahead of the wall clock. */
    double start = now_s();
    int state = cpu_Running, rc = 0;
    unsigned n = 0;
    while (!stop_requested) {
        state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "omz_simavr: firmware %s at cycle %llu\n", state == cpu_Done ? "stopped" : "crashed",
                    (unsigned long long)avr->cycle);
            rc = 2;
            break;
        }
        if (++n >= 2000) {
            n = 0;
            double ahead = (double)avr->cycle / avr->frequency - (now_s() - start);
            if (ahead > 0.0005) {
                struct timespec ts = {0, (long)(ahead * 1e9)};
                nanosleep(&ts, NULL);
            }
        }
    }
    double wall = now_s() - start;
    fprintf(stderr, "omz_simavr: %.2f s simulated in %.2f s wall (%.0f%% real time)\n",
            (double)avr->cycle / avr->frequency, wall, 100.0 * avr->cycle / avr->frequency / (wall > 0 ? wall : 1));
    /* No uart_pty_stop(): its reader thread never leaves its loop, so joining it would hang;
     * ending the process ends it. Remove uart_pty's /tmp/simavr-uart0 link if it is ours. */
    char target[sizeof uart_pty.pty.slavename + 1];
    ssize_t n_target = readlink("/tmp/simavr-uart0", target, sizeof target - 1);
    if (n_target > 0) {
        target[n_target] = 0;
        if (!strcmp(target, uart_pty.pty.slavename)) unlink("/tmp/simavr-uart0");
    }
    fflush(NULL);
    _exit(rc); /* not avr_terminate(): it can block on the same thread */
}
