/* Co-simulation harness: the serial box firmware (the very ELF that is flashed) in simavr,
 * UART0 on a pty (simavr's uart_pty part), the arm in a Python process (drivers/sim_arm.py
 * through drivers/emulators/firmware_box.py) in lockstep with the simulated AVR time.
 *
 * Every step of --step-us of AVR time the harness sends the plant what the pins did and waits
 * for its answer before simulating the next step:
 *
 *   harness -> plant  (struct step_report, 84 bytes, little-endian)
 *     cycle           AVR cycle at the end of the step
 *     drive[3]        mean of (PWM pin level x direction) over the step, -1..1 of the supply:
 *                     the pin is the timer's compare output while OC4x is connected (COM4x1),
 *                     else PORTH; direction +1 for INA=1 INB=0, -1 for INA=0 INB=1, else 0
 *                     (INA = INB: the VNH5019 brakes)
 *     pwm_off_cycle[3] cycle of the last falling edge of the drive (the present cycle while
 *                     the drive is on): "the PWM stopped at"
 *     dropped         frames taken off the box-to-host wire since the last report
 *     rt_cycles       last request-to-reply time: the request's 0x00 into the UART to the
 *                     reply's 0x00 out of it (simavr's pty part feeds host bytes in bursts once
 *                     per millisecond of AVR time, so the request's own first byte says little)
 *     request_end_cycle  cycle at which the last request's 0x00 went into the UART
 *     resets          times the AVR restarted at address 0 (its watchdog, a crash) so far
 *   plant -> harness  (struct plant_reply, 28 bytes)
 *     counts[3]       encoder positions [x4 counts] to reach during the next step: the
 *                     harness spreads the edges evenly over it on PB0..PB5
 *     switches        bit j-1: home switch of axis j closed (pin LOW for the bits of
 *                     --home-active-low, HIGH for the others)
 *     estop           1: the e-stop chain is open (PE4 HIGH)
 *     amp_fault       bit j-1: EN/DIAG of axis j pulled LOW
 *     quit            1: end the simulation
 *     cs_mv[3]        current-sense voltages on ADC0..2 [mV]
 *     drop            frames to take off the box-to-host wire from now on (-1: all)
 *
 * Options: --elf FILE (required), --plant-fd N (required), --step-us N (1000),
 * --realtime (never run ahead of the wall clock, and never faster than it to make up a lag),
 * --home-active-low MASK (7).
 * Prints "pty PATH" on stdout once the pty exists.  Exit 0 on quit or when the plant closes
 * the socket; 1 on a bad argument, a firmware that does not load, or a crashed AVR. */
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_io.h"
#include "sim_irq.h"
#include "avr_adc.h"
#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_timer.h"
#include "avr_uart.h"
#include "parts/uart_pty.h"

#define F_CPU_HZ 16000000u
/* ATmega2560 data-space addresses */
#define ADDR_PORTA 0x22
#define ADDR_TCCR4A 0xA0
#define ADDR_PORTH 0x102

struct __attribute__((packed)) step_report {
    uint64_t cycle;
    double drive[3];
    uint64_t pwm_off_cycle[3];
    uint32_t dropped;
    uint32_t rt_cycles;
    uint64_t request_end_cycle;
    uint32_t resets;
};

struct __attribute__((packed)) plant_reply {
    int32_t counts[3];
    uint8_t switches, estop, amp_fault, quit;
    uint16_t cs_mv[3];
    int16_t reserved;
    int32_t drop;
};

static avr_t *avr;
static uart_pty_t pty;

/* --- the drive outputs ------------------------------------------------------------------- */
static uint8_t comp_level[3], com_on[3], porth_level[3];
static int8_t dir_sign[3];
static int8_t drive_now[3];
static uint64_t last_event_cycle;
static double drive_integral[3];
static uint64_t pwm_off_cycle[3];

static void drive_integrate(void)
{
    uint64_t now = avr->cycle;
    uint64_t span = now - last_event_cycle;
    for (int j = 0; j < 3; j++)
        drive_integral[j] += (double)drive_now[j] * (double)span;
    last_event_cycle = now;
}

static void drive_update(void)
{
    for (int j = 0; j < 3; j++) {
        uint8_t pin = com_on[j] ? comp_level[j] : porth_level[j];
        int8_t d = (int8_t)(pin ? dir_sign[j] : 0);
        if (drive_now[j] != 0 && d == 0)
            pwm_off_cycle[j] = avr->cycle;
        drive_now[j] = d;
    }
}

static void on_comp(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    int j = (int)(intptr_t)param;
    drive_integrate();
    comp_level[j] = value & 1;
    drive_update();
}

static void on_tccr4a(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)a; (void)addr; (void)param;
    drive_integrate();
    com_on[0] = (v >> 7) & 1;   /* COM4A1 */
    com_on[1] = (v >> 5) & 1;   /* COM4B1 */
    com_on[2] = (v >> 3) & 1;   /* COM4C1 */
    drive_update();
}

static void on_porta(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)a; (void)addr; (void)param;
    drive_integrate();
    for (int j = 0; j < 3; j++) {
        int ina = (v >> (2 * j)) & 1, inb = (v >> (2 * j + 1)) & 1;
        dir_sign[j] = (int8_t)(ina && !inb ? 1 : inb && !ina ? -1 : 0);
    }
    drive_update();
}

static void on_porth(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)a; (void)addr; (void)param;
    drive_integrate();
    for (int j = 0; j < 3; j++)
        porth_level[j] = (v >> (3 + j)) & 1;
    drive_update();
}

/* --- the box-to-host wire: whole frames, or dropped ---------------------------------------- */
static uint8_t tx_frame[512];
static size_t tx_len;
static int32_t drop_pending;       /* -1: all */
static uint32_t dropped_frames;
static uint64_t rx_frame_start_cycle;
static int rx_in_frame;
static uint32_t last_rt_cycles;
static uint64_t request_end_cycle;
static uint32_t resets;

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    if (tx_len < sizeof tx_frame)
        tx_frame[tx_len++] = (uint8_t)value;
    if (value != 0)
        return;
    if (tx_len > 1) {
        last_rt_cycles = (uint32_t)(avr->cycle - request_end_cycle);
        if (drop_pending != 0) {
            dropped_frames++;
            if (drop_pending > 0)
                drop_pending--;
            tx_len = 0;
            return;
        }
    }
    for (size_t i = 0; i < tx_len; i++)
        avr_raise_irq(pty.irq + IRQ_UART_PTY_BYTE_IN, tx_frame[i]);
    tx_len = 0;
}

static void on_uart_in(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    if (!rx_in_frame && value != 0) {
        rx_in_frame = 1;
        rx_frame_start_cycle = avr->cycle;
    } else if (value == 0 && rx_in_frame) {
        rx_in_frame = 0;
        request_end_cycle = avr->cycle;
    }
}

/* --- the encoder inputs --------------------------------------------------------------------- */
/* --- input pins, driven from outside: simavr's "external" levels, so that the firmware's
 * pull-up writes to PORTx cannot override what the wiring drives ------------------------------ */
static avr_ioport_external_t ext_b = {.name = 'B'}, ext_c = {.name = 'C'}, ext_e = {.name = 'E'};

static void drive_pin(avr_ioport_external_t *ext, avr_irq_t *irq, int bit, int level)
{
    ext->mask |= 1u << bit;
    if (level)
        ext->value |= 1u << bit;
    else
        ext->value &= ~(1u << bit);
    avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(ext->name), ext);
    avr_raise_irq(irq, level);
}

static const uint8_t GRAY[4] = {0x0, 0x1, 0x3, 0x2};   /* bit 0 = P0, bit 1 = P1 */
static int64_t enc_pos[3], enc_target[3];
static uint64_t enc_interval[3];
static avr_irq_t *pin_b[6];

static void encoder_edge(int j)
{
    uint8_t before = GRAY[enc_pos[j] & 3];
    enc_pos[j] += enc_target[j] > enc_pos[j] ? 1 : -1;
    uint8_t after = GRAY[enc_pos[j] & 3];
    uint8_t changed = before ^ after;
    for (int k = 0; k < 2; k++)
        if (changed & (1 << k))
            drive_pin(&ext_b, pin_b[2 * j + k], 2 * j + k, (after >> k) & 1);
}

/* Edges are simavr cycle timers, so they land on their exact cycle even while the AVR sleeps. */
static avr_cycle_count_t encoder_timer(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a;
    int j = (int)(intptr_t)param;
    encoder_edge(j);
    return enc_pos[j] == enc_target[j] ? 0 : when + enc_interval[j];
}

static void encoder_schedule(uint64_t step_cycles)
{
    for (int j = 0; j < 3; j++) {
        avr_cycle_timer_cancel(avr, encoder_timer, (void *)(intptr_t)j);
        int64_t n = enc_target[j] - enc_pos[j];
        if (n < 0)
            n = -n;
        if (n == 0)
            continue;
        enc_interval[j] = step_cycles / (uint64_t)n;
        if (enc_interval[j] == 0)
            enc_interval[j] = 1;
        avr_cycle_timer_register(avr, enc_interval[j] / 2 + 1, encoder_timer, (void *)(intptr_t)j);
    }
}

static volatile int step_done;

static avr_cycle_count_t step_timer(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a; (void)when; (void)param;
    step_done = 1;
    return 0;
}

/* --- main ------------------------------------------------------------------------------------ */
/* simavr's default sleep callback waits the sleeping time out on the wall clock; the harness
 * keeps its own pace (--realtime), so a sleeping AVR just jumps to its next event. */
static void no_wall_sleep(struct avr_t *a, avr_cycle_count_t how_long)
{
    (void)a; (void)how_long;
}

static int read_full(int fd, void *buf, size_t n)
{
    uint8_t *p = buf;
    while (n) {
        ssize_t r = read(fd, p, n);
        if (r == 0)
            return 0;
        if (r < 0) {
            if (errno == EINTR)
                continue;
            return -1;
        }
        p += r;
        n -= (size_t)r;
    }
    return 1;
}

static int write_full(int fd, const void *buf, size_t n)
{
    const uint8_t *p = buf;
    while (n) {
        ssize_t r = write(fd, p, n);
        if (r < 0) {
            if (errno == EINTR)
                continue;
            return -1;
        }
        p += r;
        n -= (size_t)r;
    }
    return 1;
}

static double wall_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void usage(const char *why)
{
    fprintf(stderr, "cosim: %s\nusage: cosim --elf FILE --plant-fd N [--step-us N] [--realtime] "
                    "[--home-active-low MASK]\n", why);
    exit(1);
}

int main(int argc, char **argv)
{
    const char *elf = NULL;
    int plant_fd = -1, realtime = 0;
    long step_us = 1000, home_active_low = 7;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--elf") && i + 1 < argc) elf = argv[++i];
        else if (!strcmp(argv[i], "--plant-fd") && i + 1 < argc) plant_fd = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--step-us") && i + 1 < argc) step_us = strtol(argv[++i], NULL, 10);
        else if (!strcmp(argv[i], "--home-active-low") && i + 1 < argc) home_active_low = strtol(argv[++i], NULL, 0);
        else if (!strcmp(argv[i], "--realtime")) realtime = 1;
        else usage("unknown argument");
    }
    if (!elf) usage("--elf is required");
    if (plant_fd < 0) usage("--plant-fd is required");
    if (step_us < 10 || step_us > 100000) usage("--step-us must be 10..100000");

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "cosim: cannot read the firmware ELF %s\n", elf);
        return 1;
    }
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr) {
        fprintf(stderr, "cosim: this simavr has no atmega2560\n");
        return 1;
    }
    avr_init(avr);
    avr->frequency = F_CPU_HZ;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr->log = LOG_ERROR;
    avr->sleep = no_wall_sleep;
    avr_load_firmware(avr, &fw);
    /* simavr polls a low external-interrupt pin every cycle in case it is level-triggered, even
     * when the firmware never selects that mode (it uses INT4 on both edges): a sleeping AVR
     * would then advance one cycle at a time. */
    for (uint8_t i = 0; i < 8; i++)
        avr_extint_set_strict_lvl_trig(avr, i, 0);

    /* UART0 <-> pty, with the box-to-host direction through on_uart_out (frame dropping). */
    uart_pty_init(avr, &pty);
    uart_pty_connect(&pty, '0');
    avr_irq_t *uart_out = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT);
    avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_unconnect_irq(uart_out, pty.irq + IRQ_UART_PTY_BYTE_IN);
    avr_irq_register_notify(uart_out, on_uart_out, NULL);
    avr_irq_register_notify(uart_in, on_uart_in, NULL);

    for (int j = 0; j < 3; j++)
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TIMER_GETIRQ('4'), TIMER_IRQ_OUT_COMP + j),
                                on_comp, (void *)(intptr_t)j);
    avr_register_io_write(avr, ADDR_TCCR4A, on_tccr4a, NULL);
    avr_register_io_write(avr, ADDR_PORTA, on_porta, NULL);
    avr_register_io_write(avr, ADDR_PORTH, on_porth, NULL);

    for (int k = 0; k < 6; k++) {
        pin_b[k] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), k);
        drive_pin(&ext_b, pin_b[k], k, 0);
    }
    avr_irq_t *pin_c[8], *adc[3];
    avr_irq_t *pin_estop = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('E'), 4);
    for (int k = 0; k < 8; k++)
        pin_c[k] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), k);
    for (int j = 0; j < 3; j++)
        adc[j] = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + j);

    printf("pty %s\n", pty.pty.slavename);
    fflush(stdout);

    const uint64_t step_cycles = (uint64_t)step_us * (F_CPU_HZ / 1000000u);
    double wall0 = wall_s();
    struct plant_reply in;
    memset(&in, 0, sizeof in);
    for (;;) {
        /* inputs for the step that starts now */
        for (int j = 0; j < 3; j++) {
            uint8_t closed = (in.switches >> j) & 1, active_low = (home_active_low >> j) & 1;
            drive_pin(&ext_c, pin_c[4 + j], 4 + j, active_low ? !closed : closed);
            drive_pin(&ext_c, pin_c[j], j, (in.amp_fault >> j) & 1 ? 0 : 1);
            avr_raise_irq(adc[j], in.cs_mv[j]);
            enc_target[j] = in.counts[j];
        }
        drive_pin(&ext_e, pin_estop, 4, in.estop ? 1 : 0);
        drop_pending = in.drop;
        uint64_t step_start = avr->cycle;
        encoder_schedule(step_cycles);
        step_done = 0;
        avr_cycle_timer_register(avr, step_cycles, step_timer, NULL);

        while (!step_done) {
            int state = avr_run(avr);
            if (avr->pc == 0 && avr->cycle > 16) {
                resets++;
                fprintf(stderr, "cosim: the AVR restarted at cycle %llu\n", (unsigned long long)avr->cycle);
            }
            if (state == cpu_Done || state == cpu_Crashed) {
                fprintf(stderr, "cosim: the AVR stopped (%s) at cycle %llu, pc 0x%x\n",
                        state == cpu_Done ? "done" : "crashed", (unsigned long long)avr->cycle, avr->pc);
                return 1;
            }
        }
        drive_integrate();
        struct step_report out;
        out.cycle = avr->cycle;
        for (int j = 0; j < 3; j++) {
            out.drive[j] = drive_integral[j] / (double)(avr->cycle - step_start);
            drive_integral[j] = 0.0;
            out.pwm_off_cycle[j] = drive_now[j] ? avr->cycle : pwm_off_cycle[j];
        }
        out.dropped = dropped_frames;
        dropped_frames = 0;
        out.rt_cycles = last_rt_cycles;
        out.request_end_cycle = request_end_cycle;
        out.resets = resets;
        if (write_full(plant_fd, &out, sizeof out) < 0)
            return 0;
        int r = read_full(plant_fd, &in, sizeof in);
        if (r <= 0 || in.quit)
            return 0;
        if (realtime) {
            /* At most real time, and never a burst to catch up after falling behind (a host
             * would see the arm jump): a lag is forgiven, not made up. */
            double ahead = (double)avr->cycle / F_CPU_HZ - (wall_s() - wall0);
            if (ahead > 0) {
                struct timespec ts = {(time_t)ahead, (long)((ahead - (time_t)ahead) * 1e9)};
                nanosleep(&ts, NULL);
            } else if (ahead < -0.001) {
                wall0 -= ahead;               /* in step with the wall clock again from here */
            }
        }
    }
}
