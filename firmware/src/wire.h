/* Serial box protocol v1 (docs/protocol-serial.md): framing and message layout.
 *
 * Portable C99: compiled into the AVR firmware and, with the host's gcc, into the test tool
 * firmware/tools/wire_tool.c, so the golden-byte tests check this very code against the
 * Python codec (drivers/serial_codec.py), which it shares nothing with.
 */
#ifndef WIRE_H
#define WIRE_H

#include <stdint.h>

#define WIRE_PROTOCOL_VERSION 1
#define WIRE_AXES 3
#define WIRE_MAX_PAYLOAD 64                           /* type + seq + body */
#define WIRE_MAX_RAW (WIRE_MAX_PAYLOAD + 2)           /* + crc16 */
#define WIRE_MAX_ENCODED (WIRE_MAX_RAW + 1)           /* COBS adds one byte below 254 */
#define WIRE_MAX_FRAME (WIRE_MAX_ENCODED + 1)         /* + the 0x00 delimiter */
#define WIRE_FIRMWARE_MAX 16

enum wire_type {
    MSG_HELLO = 0x01, MSG_READ = 0x02, MSG_COMMAND = 0x03, MSG_ENABLE = 0x04,
    MSG_ZERO = 0x05, MSG_ESTOP = 0x06, MSG_CLEAR = 0x07, MSG_SET_WATCHDOG = 0x08,
    MSG_INFO = 0x81, MSG_STATE = 0x82, MSG_ERROR = 0x8F
};

enum wire_error {
    ERR_BAD_LENGTH = 1, ERR_UNKNOWN_TYPE = 2, ERR_VALUE_OUT_OF_RANGE = 3, ERR_NOT_ALLOWED_NOW = 4
};

/* STATE status bits */
#define ST_AXES_ENABLED   0x0007u
#define ST_ESTOP_INPUT    (1u << 3)
#define ST_ESTOP_LATCHED  (1u << 4)
#define ST_WATCHDOG       (1u << 5)
#define ST_AMPLIFIER      (1u << 6)
#define ST_OVERCURRENT    (1u << 7)
#define ST_SUPPLY_LOW     (1u << 8)
#define ST_LATCHED_MASK   (ST_ESTOP_LATCHED | ST_WATCHDOG | ST_AMPLIFIER | ST_OVERCURRENT)

#define WIRE_DUTY_FULL 1000
#define WIRE_WATCHDOG_MIN_MS 10
#define WIRE_WATCHDOG_MAX_MS 1000
#define WIRE_STATE_PAYLOAD 27                         /* 2 + 4 + 12 + 1 + 2 + 6 */

/* Frame decoding results (negative: the frame is dropped without a reply). */
#define WIRE_BAD_COBS   (-1)
#define WIRE_BAD_LENGTH (-2)
#define WIRE_BAD_CRC    (-3)

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor). */
uint16_t wire_crc16(const uint8_t *data, uint8_t len);

/* COBS(payload + crc16 little-endian) + 0x00 into out (>= WIRE_MAX_FRAME bytes).
 * Returns the frame length including the delimiter; 0 if len is outside 2..64. */
uint8_t wire_encode_frame(const uint8_t *payload, uint8_t len, uint8_t *out);

/* Decodes one frame given without its delimiter into payload (>= WIRE_MAX_RAW bytes).
 * Returns the payload length (2..64) or WIRE_BAD_COBS / WIRE_BAD_LENGTH / WIRE_BAD_CRC. */
int8_t wire_decode_frame(const uint8_t *frame, uint8_t len, uint8_t *payload);

/* Little-endian field writers and readers. */
static inline void wire_put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void wire_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}
static inline uint16_t wire_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }

/* The STATE payload (WIRE_STATE_PAYLOAD bytes) into out. */
void wire_put_state(uint8_t *out, uint8_t seq, uint32_t time_us, const int32_t counts[3],
                    uint8_t switches, uint16_t status, const int16_t duty[3]);

/* The INFO payload into out; returns its length (firmware text truncated to 16). */
uint8_t wire_put_info(uint8_t *out, uint8_t seq, const char *firmware);

/* The ERROR payload (3 bytes) into out. */
uint8_t wire_put_error(uint8_t *out, uint8_t seq, uint8_t code);

#endif
