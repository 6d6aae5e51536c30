/* The box's rules of protocol v1 (docs/protocol-serial.md, "The box's rules"). */
#ifndef BOX_H
#define BOX_H

#include <stdint.h>

typedef struct {
    uint8_t enabled;          /* bit j-1: axis j powered */
    int16_t duty[3];          /* requested duty of powered axes [per mille], clamped */
    uint16_t latched;         /* ST_* latched bits */
    uint16_t watchdog_ms;
    uint32_t last_feed_us;    /* box clock of the last COMMAND (or of the enabling) */
} box_t;

void box_init(box_t *box);
/* One pass of the fault checks at box time now_us: the e-stop input, the amplifier-fault and
 * over-current inputs and the host watchdog; a trip zeroes the outputs before it returns. */
void box_poll(box_t *box, uint32_t now_us);
/* The reply payload to one request payload (CRC already checked); returns its length. */
uint8_t box_request(box_t *box, const uint8_t *req, uint8_t len, uint8_t *reply, uint32_t now_us);

#endif
