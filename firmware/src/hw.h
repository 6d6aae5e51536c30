/* The box's hardware, as the protocol rules (box.c) see it.  Implemented for the ATmega2560 in
 * hw_avr.c; pin map in docs/hardware-box.md. */
#ifndef HW_H
#define HW_H

#include <stdint.h>

void hw_init(void);
/* The box clock [us] from Timer1 (0.5 us ticks); wraps at 2^32. */
uint32_t hw_clock_us(void);
/* Drive the H-bridges: axis j off (both low-side switches on, PWM low) unless bit j of
 * enabled_mask is set; duty in per mille of the supply, sign = direction. */
void hw_apply(uint8_t enabled_mask, const int16_t duty[3]);
/* Every output off at once (PWM low, INA = INB = 0). */
void hw_outputs_off(void);
/* Duty [per mille] that the PWM register of axis j actually produces (the 1/800 steps). */
int16_t hw_applied_permille(uint8_t axis);
/* The e-stop chain is open (button pressed or wire broken). */
uint8_t hw_estop_active(void);
/* Bit j-1: the EN/DIAG line of axis j's H-bridge reports a fault. */
uint8_t hw_amp_fault_mask(void);
/* Bit j-1: the home switch of axis j closed, debounced. */
uint8_t hw_switches(void);
/* Bit j-1: axis j's current has stayed above the over-current threshold. */
uint8_t hw_overcurrent_mask(void);
/* Input sampling (home-switch debounce and current sense at the 1 kHz tick); call every pass. */
void hw_sample_inputs(void);
/* Encoder counters (x4 quadrature, updated in the pin-change interrupt). */
void hw_counts(int32_t out[3]);
void hw_zero_counts(uint8_t mask);

#endif
