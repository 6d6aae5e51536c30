/* Build-time configuration of the serial box firmware (ATmega2560 on an Arduino Mega 2560).
 * Every value can be overridden on the make command line, e.g. `make firmware HOME_ACTIVE_LOW=0`.
 * Pin map and wiring: docs/hardware-box.md. */
#ifndef CONFIG_H
#define CONFIG_H

#ifndef F_CPU
#define F_CPU 16000000UL
#endif

/* UART0 (the Mega's USB bridge, ATmega16U2): 1,000,000 baud 8N1 is exact at 16 MHz with U2X
 * (UBRR = 1). */
#ifndef BAUD_RATE
#define BAUD_RATE 1000000UL
#endif

/* Identity reported in INFO (<= 16 printable ASCII). */
#ifndef FIRMWARE_NAME
#define FIRMWARE_NAME "scorbot-fw 1.0"
#endif

/* PWM: Timer4 fast PWM, TOP = ICR4, no prescaler: 16 MHz / (PWM_TOP + 1) = 20 kHz, the
 * VNH5019's highest PWM frequency; PWM_TOP + 1 = 800 steps of 0.125 % of the supply. */
#define PWM_TOP 799u

/* Home switches: bit j-1 set = the switch of axis j reads LOW when closed (a microswitch to the
 * axis GND with the input's pull-up: the Scorbot's D50 wiring).  Clear a bit for a switch that
 * reads HIGH when closed. */
#ifndef HOME_ACTIVE_LOW
#define HOME_ACTIVE_LOW 0x07
#endif
/* A home switch changes state after this many equal samples, one per millisecond. */
#ifndef HOME_DEBOUNCE_MS
#define HOME_DEBOUNCE_MS 4
#endif

/* Over-current: the VNH5019's CS output (0.14 V/A at its 1.5 kOhm load, ADC reference AVcc = 5 V:
 * 34.9 mA per ADC count).  An axis whose current stays above OVERCURRENT_MA for
 * OVERCURRENT_MS consecutive milliseconds latches status bit 7.  The default is the motors'
 * stall current at 12.5 V (5.3 A, scorbot-hardware.md 1). */
#ifndef OVERCURRENT_MA
#define OVERCURRENT_MA 5300
#endif
#ifndef OVERCURRENT_MS
#define OVERCURRENT_MS 20
#endif
#define CS_MV_PER_A 140u
#define OVERCURRENT_ADC ((uint16_t)(((uint32_t)OVERCURRENT_MA * CS_MV_PER_A * 1024UL) / (5000UL * 1000UL)))

/* The box clock at reset [us]; 0 on a real box.  The test build starts it just before the 2^32
 * wrap so the wrap can be seen in a short simulation. */
#ifndef CLOCK_START_US
#define CLOCK_START_US 0UL
#endif

/* The host watchdog at power-up [ms] (protocol v1). */
#define WATCHDOG_DEFAULT_MS 50u

#endif
