/* The serial box firmware: protocol v1 (docs/protocol-serial.md) on an Arduino Mega 2560.
 *
 * One main loop; each pass: feed the AVR watchdog, read the clock, run the fault checks
 * (box_poll: a trip puts the outputs off in this pass), sample the inputs, then take the
 * received bytes up to the end of at most one frame and answer it; then sleep (idle mode)
 * until the next interrupt unless a byte is waiting.  Interrupts: the encoders (PCINT0),
 * UART0 receive and transmit, the clock's overflow, the 1 kHz tick (Timer3) and the e-stop
 * input (INT4), the last two only to wake the loop. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "box.h"
#include "hw.h"
#include "uart.h"
#include "wire.h"

/* A watchdog reset leaves the WDT running: switch it off before anything else (.init3 runs
 * before the C runtime clears RAM), as the ATmega2560 datasheet asks. */
uint8_t reset_cause __attribute__((section(".noinit")));
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void)
{
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

static box_t box;
static uint8_t frame[WIRE_MAX_ENCODED];
static uint8_t frame_len;
static uint8_t skipping;                   /* an overlong frame: drop bytes up to the next 0x00 */
static uint8_t payload[WIRE_MAX_RAW];
static uint8_t reply[WIRE_MAX_PAYLOAD];
static uint8_t out[WIRE_MAX_FRAME];
volatile uint16_t frames_dropped;

/* Takes received bytes until a frame ends; returns its payload length (0: none complete yet,
 * or the frame was dropped). */
static int8_t receive_frame(void)
{
    uint8_t b;
    while (uart_getc(&b)) {
        if (b != 0) {
            if (skipping)
                continue;
            if (frame_len == sizeof frame) {
                skipping = 1;
                frame_len = 0;
                frames_dropped++;
                continue;
            }
            frame[frame_len++] = b;
            continue;
        }
        uint8_t n = frame_len;
        frame_len = 0;
        if (skipping) {
            skipping = 0;
            continue;
        }
        if (n == 0)
            continue;                      /* an empty frame: a resynchronisation, ignored */
        int8_t len = wire_decode_frame(frame, n, payload);
        if (len < 0) {
            frames_dropped++;              /* bad COBS, length or CRC: no reply (seq unknown) */
            return 0;
        }
        return len;
    }
    return 0;
}

int main(void)
{
    hw_init();
    box_init(&box);
    uart_init();
    wdt_enable(WDTO_30MS);                 /* a hung loop resets the box, and reset is outputs off */
    sei();
    for (;;) {
        wdt_reset();
        uint32_t now = hw_clock_us();
        box_poll(&box, now);
        hw_sample_inputs();
        /* a reply must fit before the next request is taken: backpressure instead of lost replies */
        int8_t len = uart_tx_free() >= WIRE_MAX_FRAME ? receive_frame() : 0;
        if (len > 0) {
            uint8_t n = box_request(&box, payload, (uint8_t)len, reply, hw_clock_us());
            uint8_t m = wire_encode_frame(reply, n, out);
            uart_write(out, m);
        }
        /* Sleep until an interrupt; checking for a waiting byte with interrupts off and sleeping
         * right after sei (which takes effect after the next instruction) loses no wake-up. */
        cli();
        if (!uart_rx_pending() || uart_tx_free() < WIRE_MAX_FRAME) {
            set_sleep_mode(SLEEP_MODE_IDLE);
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
