/* Host build of the firmware's wire code (src/wire.c) for the golden-byte tests
 * (tests/test_firmware_wire.py).  One request per stdin line, one answer per stdout line:
 *
 *   crc HEX                     -> 4 hex digits
 *   frame HEX                   -> the wire frame of payload HEX (with the 0x00), or "error"
 *   decode HEX                  -> "ok PAYLOAD_HEX" or bad_cobs / bad_length / bad_crc
 *   state SEQ TIME C1 C2 C3 SWITCHES STATUS D1 D2 D3   -> the STATE payload (decimal fields)
 *   info SEQ TEXT               -> the INFO payload
 *   error SEQ CODE              -> the ERROR payload
 * A line it cannot parse gets "usage: ..." and the tool goes on. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "wire.h"

static int parse_hex(const char *s, uint8_t *out, int max)
{
    int n = 0;
    while (*s == ' ')
        s++;
    while (s[0] && s[0] != '\n') {
        unsigned v;
        if (n == max || sscanf(s, "%2x", &v) != 1 || !s[1] || s[1] == '\n')
            return -1;
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

static void print_hex(const uint8_t *p, int n)
{
    for (int i = 0; i < n; i++)
        printf("%02x", p[i]);
    printf("\n");
}

int main(void)
{
    char line[1024];
    uint8_t in[256], out[256];
    while (fgets(line, sizeof line, stdin)) {
        if (!strncmp(line, "crc ", 4)) {
            int n = parse_hex(line + 4, in, sizeof in);
            if (n < 0 || n > 255) { printf("usage: crc HEX\n"); goto next; }
            printf("%04x\n", wire_crc16(in, (uint8_t)n));
        } else if (!strncmp(line, "frame ", 6)) {
            int n = parse_hex(line + 6, in, sizeof in);
            uint8_t m = n < 0 || n > 255 ? 0 : wire_encode_frame(in, (uint8_t)n, out);
            if (!m) { printf("error\n"); goto next; }
            print_hex(out, m);
        } else if (!strncmp(line, "decode ", 7)) {
            int n = parse_hex(line + 7, in, sizeof in);
            if (n < 0 || n > 255) { printf("usage: decode HEX\n"); goto next; }
            int8_t r = wire_decode_frame(in, (uint8_t)n, out);
            if (r == WIRE_BAD_COBS) printf("bad_cobs\n");
            else if (r == WIRE_BAD_LENGTH) printf("bad_length\n");
            else if (r == WIRE_BAD_CRC) printf("bad_crc\n");
            else { printf("ok "); print_hex(out, r); }
        } else if (!strncmp(line, "state ", 6)) {
            unsigned seq, sw, status; unsigned long t; long c[3]; int d[3];
            if (sscanf(line + 6, "%u %lu %ld %ld %ld %u %u %d %d %d", &seq, &t, &c[0], &c[1], &c[2],
                       &sw, &status, &d[0], &d[1], &d[2]) != 10) { printf("usage: state ...\n"); goto next; }
            int32_t counts[3] = {(int32_t)c[0], (int32_t)c[1], (int32_t)c[2]};
            int16_t duty[3] = {(int16_t)d[0], (int16_t)d[1], (int16_t)d[2]};
            wire_put_state(out, (uint8_t)seq, (uint32_t)t, counts, (uint8_t)sw, (uint16_t)status, duty);
            print_hex(out, WIRE_STATE_PAYLOAD);
        } else if (!strncmp(line, "info ", 5)) {
            unsigned seq; char text[64] = "";
            if (sscanf(line + 5, "%u %63[^\n]", &seq, text) < 1) { printf("usage: info SEQ TEXT\n"); goto next; }
            print_hex(out, wire_put_info(out, (uint8_t)seq, text));
        } else if (!strncmp(line, "error ", 6)) {
            unsigned seq, code;
            if (sscanf(line + 6, "%u %u", &seq, &code) != 2) { printf("usage: error SEQ CODE\n"); goto next; }
            print_hex(out, wire_put_error(out, (uint8_t)seq, (uint8_t)code));
        } else {
            printf("usage: crc|frame|decode|state|info|error ...\n");
        }
    next:
        fflush(stdout);
    }
    return 0;
}
