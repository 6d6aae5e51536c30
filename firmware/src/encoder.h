#ifndef ENCODER_H
#define ENCODER_H
#include <stdint.h>
/* Counts of axes 1..3 (x4); written only by the PCINT0 interrupt, read and zeroed with it masked. */
extern volatile int32_t encoder_count[3];
void encoder_init(void);
#endif
