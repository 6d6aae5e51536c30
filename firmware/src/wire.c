/* Framing and message layout of protocol v1; see wire.h. */
#include "wire.h"

uint16_t wire_crc16(const uint8_t *data, uint8_t len)
{
    /* Byte-wise CRC-CCITT without a table (256 words would cost 512 bytes of flash): the
     * polynomial x^16 + x^12 + x^5 + 1 folded into three shifts of the top nibble pair. */
    uint16_t crc = 0xFFFF;
    while (len--) {
        uint8_t x = (uint8_t)(crc >> 8) ^ *data++;
        x ^= x >> 4;
        crc = (uint16_t)((crc << 8) ^ ((uint16_t)x << 12) ^ ((uint16_t)x << 5) ^ x);
    }
    return crc;
}

uint8_t wire_encode_frame(const uint8_t *payload, uint8_t len, uint8_t *out)
{
    if (len < 2 || len > WIRE_MAX_PAYLOAD)
        return 0;
    uint16_t crc = wire_crc16(payload, len);
    uint8_t code_at = 0, n = 1;               /* out[code_at] gets the block's code byte */
    for (uint8_t i = 0; i < len + 2; i++) {
        uint8_t b = i < len ? payload[i] : (uint8_t)(i == len ? crc : crc >> 8);
        if (b == 0) {
            out[code_at] = (uint8_t)(n - code_at);
            code_at = n++;
        } else {
            out[n++] = b;                      /* blocks stay below 254 bytes: frames are <= 66 */
        }
    }
    out[code_at] = (uint8_t)(n - code_at);
    out[n++] = 0x00;
    return n;
}

int8_t wire_decode_frame(const uint8_t *frame, uint8_t len, uint8_t *payload)
{
    if (len == 0)
        return WIRE_BAD_COBS;
    if (len > WIRE_MAX_ENCODED)
        return WIRE_BAD_LENGTH;
    uint8_t i = 0, n = 0;
    while (i < len) {
        uint8_t code = frame[i];
        if (code == 0 || (uint16_t)i + code > len)
            return WIRE_BAD_COBS;
        for (uint8_t k = 1; k < code; k++) {
            uint8_t b = frame[i + k];
            if (b == 0)
                return WIRE_BAD_COBS;
            payload[n++] = b;                  /* n < len <= 67 bytes: the caller's buffer holds it */
        }
        i = (uint8_t)(i + code);
        if (code != 0xFF && i < len)
            payload[n++] = 0;
    }
    if (n < 4 || n > WIRE_MAX_RAW)
        return WIRE_BAD_LENGTH;
    n -= 2;
    if (wire_crc16(payload, n) != wire_get_u16(payload + n))
        return WIRE_BAD_CRC;
    return (int8_t)n;
}

void wire_put_state(uint8_t *out, uint8_t seq, uint32_t time_us, const int32_t counts[3],
                    uint8_t switches, uint16_t status, const int16_t duty[3])
{
    out[0] = MSG_STATE;
    out[1] = seq;
    wire_put_u32(out + 2, time_us);
    for (uint8_t j = 0; j < 3; j++)
        wire_put_u32(out + 6 + 4 * j, (uint32_t)counts[j]);
    out[18] = switches;
    wire_put_u16(out + 19, status);
    for (uint8_t j = 0; j < 3; j++)
        wire_put_u16(out + 21 + 2 * j, (uint16_t)duty[j]);
}

uint8_t wire_put_info(uint8_t *out, uint8_t seq, const char *firmware)
{
    out[0] = MSG_INFO;
    out[1] = seq;
    out[2] = WIRE_PROTOCOL_VERSION;
    out[3] = WIRE_AXES;
    uint8_t n = 4;
    while (*firmware && n < 4 + WIRE_FIRMWARE_MAX)
        out[n++] = (uint8_t)*firmware++;
    return n;
}

uint8_t wire_put_error(uint8_t *out, uint8_t seq, uint8_t code)
{
    out[0] = MSG_ERROR;
    out[1] = seq;
    out[2] = code;
    return 3;
}
