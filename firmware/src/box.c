/* The protocol v1 rules of the box: power-up off, the host watchdog and its latch, the e-stop,
 * amplifier and over-current latches, ENABLE refused while latched, CLEAR only clearing causes
 * that are gone.  Every trip puts the outputs off before the function that detected it returns. */
#include "box.h"
#include "config.h"
#include "hw.h"
#include "wire.h"

static const char firmware_name[] = FIRMWARE_NAME;

void box_init(box_t *box)
{
    box->enabled = 0;
    for (uint8_t j = 0; j < 3; j++)
        box->duty[j] = 0;
    box->latched = 0;
    box->watchdog_ms = WATCHDOG_DEFAULT_MS;
    box->last_feed_us = 0;
    hw_outputs_off();
}

static void trip(box_t *box, uint16_t bit)
{
    hw_outputs_off();                 /* first: nothing below may delay the outputs going off */
    box->latched |= bit;
    box->enabled = 0;
    for (uint8_t j = 0; j < 3; j++)
        box->duty[j] = 0;
}

/* Latched bits whose cause is present now (CLEAR keeps them; ENABLE is refused). */
static uint16_t present_causes(void)
{
    uint16_t c = 0;
    if (hw_estop_active())
        c |= ST_ESTOP_LATCHED;
    if (hw_amp_fault_mask())
        c |= ST_AMPLIFIER;
    if (hw_overcurrent_mask())
        c |= ST_OVERCURRENT;
    return c;
}

void box_poll(box_t *box, uint32_t now_us)
{
    uint16_t causes = present_causes();
    if (causes & ~box->latched)
        trip(box, causes);
    if (box->enabled && (uint32_t)(now_us - box->last_feed_us) >= (uint32_t)box->watchdog_ms * 1000u)
        trip(box, ST_WATCHDOG);
}

static uint16_t status(const box_t *box)
{
    uint16_t s = box->latched | box->enabled;
    if (hw_estop_active())
        s |= ST_ESTOP_INPUT;
    return s;
}

static uint8_t state_reply(const box_t *box, uint8_t seq, uint8_t *reply, uint32_t now_us)
{
    int32_t counts[3];
    int16_t duty[3];
    hw_counts(counts);
    for (uint8_t j = 0; j < 3; j++)
        duty[j] = (box->enabled >> j) & 1 ? hw_applied_permille(j) : 0;
    wire_put_state(reply, seq, now_us, counts, hw_switches(), status(box), duty);
    return WIRE_STATE_PAYLOAD;
}

static int16_t clamp_duty(int16_t d)
{
    return d > WIRE_DUTY_FULL ? WIRE_DUTY_FULL : d < -WIRE_DUTY_FULL ? -WIRE_DUTY_FULL : d;
}

/* The body size each request type needs (-1: not a request the box accepts). */
static int8_t body_size(uint8_t type)
{
    switch (type) {
    case MSG_HELLO: case MSG_READ: case MSG_ESTOP: case MSG_CLEAR: return 0;
    case MSG_COMMAND: return 6;
    case MSG_ENABLE: case MSG_ZERO: return 1;
    case MSG_SET_WATCHDOG: return 2;
    default: return -1;
    }
}

uint8_t box_request(box_t *box, const uint8_t *req, uint8_t len, uint8_t *reply, uint32_t now_us)
{
    uint8_t type = req[0], seq = req[1];
    const uint8_t *body = req + 2;
    int8_t need = body_size(type);
    if (need < 0)
        return wire_put_error(reply, seq, ERR_UNKNOWN_TYPE);   /* INFO, STATE, ERROR included */
    if (len - 2 != need)
        return wire_put_error(reply, seq, ERR_BAD_LENGTH);
    switch (type) {
    case MSG_HELLO:
        return wire_put_info(reply, seq, firmware_name);
    case MSG_COMMAND:
        for (uint8_t j = 0; j < 3; j++)
            box->duty[j] = clamp_duty((int16_t)wire_get_u16(body + 2 * j));
        box->last_feed_us = now_us;
        hw_apply(box->enabled, box->duty);
        break;
    case MSG_ENABLE: {
        uint8_t mask = body[0];
        if (mask & ~0x07)
            return wire_put_error(reply, seq, ERR_VALUE_OUT_OF_RANGE);
        if (mask && (box->latched || present_causes()))
            return wire_put_error(reply, seq, ERR_NOT_ALLOWED_NOW);
        if (mask && !box->enabled)
            box->last_feed_us = now_us;       /* the watchdog runs from the enabling */
        for (uint8_t j = 0; j < 3; j++)
            if (!((box->enabled >> j) & 1) || !((mask >> j) & 1))
                box->duty[j] = 0;             /* an axis starts from 0: motion needs a COMMAND */
        box->enabled = mask;
        hw_apply(box->enabled, box->duty);
        break;
    }
    case MSG_ZERO:
        if (body[0] & ~0x07)
            return wire_put_error(reply, seq, ERR_VALUE_OUT_OF_RANGE);
        hw_zero_counts(body[0]);
        break;
    case MSG_ESTOP:
        trip(box, ST_ESTOP_LATCHED);
        break;
    case MSG_CLEAR:
        box->latched &= present_causes();
        break;
    case MSG_SET_WATCHDOG: {
        uint16_t ms = wire_get_u16(body);
        if (ms < WIRE_WATCHDOG_MIN_MS || ms > WIRE_WATCHDOG_MAX_MS)
            return wire_put_error(reply, seq, ERR_VALUE_OUT_OF_RANGE);
        box->watchdog_ms = ms;
        break;
    }
    default:                                  /* MSG_READ */
        break;
    }
    return state_reply(box, seq, reply, now_us);
}
