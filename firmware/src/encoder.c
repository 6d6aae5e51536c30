/* x4 quadrature decoding of the three motor encoders in one pin-change interrupt.
 *
 * Channels P0/P1 of axis j are on PB(2j)/PB(2j+1) (Arduino D53/D52, D51/D50, D10/D11), all six in
 * PCINT0.  The interrupt reads the port once and decodes every axis from the previous and the
 * new 2-bit state through a 16-entry table, without a branch, so its time is the same on every
 * path: firmware/tools/isr_cycles.py counts it from the compiled code (docs/hardware-box.md,
 * "Encoder timing").  A step of two states at once (an edge missed) decodes as 0. */
#include <avr/interrupt.h>
#include <avr/io.h>

#include "encoder.h"

volatile int32_t encoder_count[3];
static uint8_t encoder_prev;

/* QDEC[(prev << 2) | now] with bit 0 = P0, bit 1 = P1; P0 leading P1 counts up:
 * 00 -> 01 -> 11 -> 10 -> 00 is +1 per step. */
static const int8_t QDEC[16] = {
     0, +1, -1,  0,
    -1,  0,  0, +1,
    +1,  0,  0, -1,
     0, -1, +1,  0,
};

void encoder_init(void)
{
    DDRB &= (uint8_t)~0x3F;          /* inputs; the box's 2.2 kOhm pull-ups hold the lines */
    encoder_prev = PINB & 0x3F;
    PCMSK0 = 0x3F;
    PCIFR = _BV(PCIF0);
    PCICR |= _BV(PCIE0);
}

ISR(PCINT0_vect)
{
    uint8_t now = PINB;
    uint8_t prev = encoder_prev;
    encoder_prev = now;
    encoder_count[0] += QDEC[((prev << 2) & 0x0C) | (now & 0x03)];
    encoder_count[1] += QDEC[(prev & 0x0C) | ((now >> 2) & 0x03)];
    encoder_count[2] += QDEC[((prev >> 2) & 0x0C) | ((now >> 4) & 0x03)];
}
