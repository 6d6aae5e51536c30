/* The box's hardware on the ATmega2560 (Arduino Mega 2560); pin map in docs/hardware-box.md.
 *
 *   PWM       OC4A/OC4B/OC4C = PH3/PH4/PH5 (D6/D7/D8) -> VNH5019 PWM of axes 1/2/3
 *   direction PA0..PA5 (D22..D27)                   -> INA1 INB1 INA2 INB2 INA3 INB3
 *   EN/DIAG   PC0/PC1/PC2 (D37/D36/D35), low = fault
 *   home      PC4/PC5/PC6 (D33/D32/D31), pull-ups
 *   e-stop    PE4 (D2, INT4), pull-up: high = the chain is open (pressed or broken)
 *   CS        ADC0/ADC1/ADC2 (A0/A1/A2)
 *   encoders  PB0..PB5 (encoder.c)
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "config.h"
#include "encoder.h"
#include "hw.h"

#define DIR_MASK 0x3Fu
#define COM_ALL (_BV(COM4A1) | _BV(COM4B1) | _BV(COM4C1))
#define DIAG_MASK 0x07u
#define ESTOP_BIT _BV(PE4)

static volatile uint32_t clock_overflows;   /* Timer1 overflows: 32768 us each */
static int16_t applied[3];                  /* the duty the PWM registers produce [per mille] */
static uint8_t home_state, home_count[3];
static uint8_t oc_ms[3], oc_mask;
static uint16_t cs_adc[3];
static uint8_t adc_channel;

static volatile uint16_t *const OCR[3] = {&OCR4A, &OCR4B, &OCR4C};
static const uint8_t COM[3] = {_BV(COM4A1), _BV(COM4B1), _BV(COM4C1)};

void hw_outputs_off(void)
{
    TCCR4A &= (uint8_t)~COM_ALL;     /* the pins fall back to PORTH = 0 at once */
    PORTA &= (uint8_t)~DIR_MASK;     /* INA = INB = 0: both low sides on, the motor braked */
    OCR4A = 0;
    OCR4B = 0;
    OCR4C = 0;
    applied[0] = applied[1] = applied[2] = 0;
}

void hw_init(void)
{
    /* Outputs first, already off: PWM pins low, direction pins low. */
    PORTH &= (uint8_t)~(_BV(PH3) | _BV(PH4) | _BV(PH5));
    DDRH |= _BV(PH3) | _BV(PH4) | _BV(PH5);
    PORTA &= (uint8_t)~DIR_MASK;
    DDRA |= DIR_MASK;
    TCCR4A = _BV(WGM41);                          /* fast PWM, TOP = ICR4 (mode 14), outputs off */
    TCCR4B = _BV(WGM43) | _BV(WGM42) | _BV(CS40); /* no prescaler: 20 kHz */
    ICR4 = PWM_TOP;
    hw_outputs_off();

    /* Inputs: DIAG and home with pull-ups; the e-stop input with its pull-up and an interrupt on
     * either edge, which only wakes the main loop (it reads the pin in its next pass). */
    DDRC = 0;
    PORTC = DIAG_MASK | 0x70;
    DDRE &= (uint8_t)~ESTOP_BIT;
    PORTE |= ESTOP_BIT;
    EICRB = (uint8_t)((EICRB & ~(_BV(ISC41) | _BV(ISC40))) | _BV(ISC40));   /* any logical change */
    EIFR = _BV(INTF4);
    EIMSK |= _BV(INT4);

    /* The 1 kHz tick: Timer3 CTC, /64, OCR3A = 249.  Its interrupt wakes the main loop for the
     * input sampling and the watchdog checks. */
    TCCR3A = 0;
    TCCR3B = _BV(WGM32) | _BV(CS31) | _BV(CS30);
    OCR3A = 249;
    TIMSK3 = _BV(OCIE3A);

    /* The clock: Timer1 normal mode, /8 = 2 MHz. */
    clock_overflows = (uint32_t)(CLOCK_START_US / 32768UL);
    TCCR1A = 0;
    TCCR1B = _BV(CS11);
    TCNT1 = (uint16_t)((CLOCK_START_US % 32768UL) * 2u);   /* the part below one overflow */
    TIMSK1 = _BV(TOIE1);

    /* ADC: AVcc reference, /128 = 125 kHz (a conversion takes 104 us), channel 0 first. */
    ADMUX = _BV(REFS0);
    ADCSRA = _BV(ADEN) | _BV(ADSC) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);
    adc_channel = 0;

    encoder_init();
}

ISR(TIMER1_OVF_vect)
{
    clock_overflows++;
}

static volatile uint8_t tick_pending;

ISR(TIMER3_COMPA_vect)
{
    tick_pending = 1;
}

EMPTY_INTERRUPT(INT4_vect)

uint32_t hw_clock_us(void)
{
    uint32_t hi;
    uint16_t lo;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        hi = clock_overflows;
        lo = TCNT1;
        if ((TIFR1 & _BV(TOV1)) && lo < 0x8000u)
            hi++;                                 /* overflowed before TCNT1 was read */
    }
    return (hi << 15) + (lo >> 1);                /* 2^16 ticks of 0.5 us = 2^15 us; wraps at 2^32 */
}

void hw_apply(uint8_t enabled_mask, const int16_t duty[3])
{
    uint8_t dir = 0, com = 0;
    uint16_t ocr[3];
    for (uint8_t j = 0; j < 3; j++) {
        int16_t d = (enabled_mask >> j) & 1 ? duty[j] : 0;
        uint16_t mag = (uint16_t)(d < 0 ? -d : d);
        ocr[j] = (uint16_t)(((uint32_t)mag * (PWM_TOP + 1u) + 500u) / 1000u);
        /* what the register produces, back in per mille, with the command's sign */
        int16_t back = (int16_t)(((uint32_t)ocr[j] * 1000u + (PWM_TOP + 1u) / 2u) / (PWM_TOP + 1u));
        applied[j] = d < 0 ? -back : back;
        if (ocr[j]) {
            com |= COM[j];
            dir |= (uint8_t)((d > 0 ? 0x01 : 0x02) << (2 * j));   /* INA for +, INB for - */
        }
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        *OCR[0] = ocr[0];
        *OCR[1] = ocr[1];
        *OCR[2] = ocr[2];
        PORTA = (uint8_t)((PORTA & ~DIR_MASK) | dir);
        TCCR4A = (uint8_t)((TCCR4A & ~COM_ALL) | com);
    }
}

int16_t hw_applied_permille(uint8_t axis)
{
    return applied[axis];
}

uint8_t hw_estop_active(void)
{
    return (PINE & ESTOP_BIT) != 0;
}

uint8_t hw_amp_fault_mask(void)
{
    return (uint8_t)(~PINC & DIAG_MASK);
}

uint8_t hw_switches(void)
{
    return home_state;
}

uint8_t hw_overcurrent_mask(void)
{
    return oc_mask;
}

static void sample_adc(void)
{
    if (ADCSRA & _BV(ADSC))
        return;                                   /* conversion still running */
    cs_adc[adc_channel] = ADC;
    adc_channel = adc_channel == 2 ? 0 : (uint8_t)(adc_channel + 1);
    ADMUX = (uint8_t)(_BV(REFS0) | adc_channel);
    ADCSRA |= _BV(ADSC);
}

void hw_sample_inputs(void)
{
    sample_adc();
    if (!tick_pending)
        return;
    tick_pending = 0;
    uint8_t closed = (uint8_t)((((PINC >> 4) & 0x07) ^ HOME_ACTIVE_LOW) & 0x07);
    for (uint8_t j = 0; j < 3; j++) {
        uint8_t bit = (uint8_t)(1u << j);
        if ((closed ^ home_state) & bit) {
            if (++home_count[j] >= HOME_DEBOUNCE_MS) {
                home_state ^= bit;
                home_count[j] = 0;
            }
        } else {
            home_count[j] = 0;
        }
        if (cs_adc[j] > OVERCURRENT_ADC) {
            if (oc_ms[j] < OVERCURRENT_MS)
                oc_ms[j]++;
        } else {
            oc_ms[j] = 0;
        }
        if (oc_ms[j] >= OVERCURRENT_MS)
            oc_mask |= bit;
        else
            oc_mask &= (uint8_t)~bit;
    }
}

void hw_counts(int32_t out[3])
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        out[0] = encoder_count[0];
        out[1] = encoder_count[1];
        out[2] = encoder_count[2];
    }
}

void hw_zero_counts(uint8_t mask)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        for (uint8_t j = 0; j < 3; j++)
            if ((mask >> j) & 1)
                encoder_count[j] = 0;
    }
}
