/* The omnizen serial link in C: CRC-16/CCITT-FALSE, COBS, a byte-wise frame receiver and a
 * frame builder. Plain C99 (also compiled on the host by the tests), no Arduino calls.
 * Wire format (docs/protocol.md): 0x00 | COBS(id | seq | payload | crc16 LE) | 0x00. */
#ifndef OMNIZEN_LINK_H
#define OMNIZEN_LINK_H

#include <stdint.h>
#include <string.h>

#include "omnizen_proto.h"

#define OMZ_RAW_MAX (OMZ_HEADER_SIZE + OMZ_MAX_PAYLOAD + OMZ_CRC_SIZE)
#define OMZ_WIRE_MAX (OMZ_MAX_FRAME + 2) /* with both delimiters */

static inline uint16_t omz_crc16(const uint8_t *data, uint8_t n) {
    uint16_t crc = 0xFFFF;
    while (n--) {
        crc ^= (uint16_t)(*data++) << 8;
        for (uint8_t bit = 0; bit < 8; ++bit) {
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

/* COBS-encode n bytes into dst (n + n/254 + 1 bytes of room); returns the encoded length. */
static inline uint8_t omz_cobs_encode(const uint8_t *src, uint8_t n, uint8_t *dst) {
    uint8_t code_at = 0, out = 1, code = 1;
    for (uint8_t i = 0; i < n; ++i) {
        if (src[i] == 0) {
            dst[code_at] = code;
            code_at = out++;
            code = 1;
        } else {
            dst[out++] = src[i];
            if (++code == 0xFF) {
                dst[code_at] = code;
                code_at = out++;
                code = 1;
            }
        }
    }
    dst[code_at] = code;
    return out;
}

/* Decode a COBS block (no delimiters); returns the decoded length, or -1 if malformed. */
static inline int16_t omz_cobs_decode(const uint8_t *src, uint8_t n, uint8_t *dst) {
    uint8_t i = 0, out = 0;
    while (i < n) {
        uint8_t code = src[i++];
        if (code == 0 || (uint16_t)i + code - 1 > n) return -1;
        for (uint8_t k = 1; k < code; ++k) {
            if (src[i] == 0) return -1;
            dst[out++] = src[i++];
        }
        if (code != 0xFF && i < n) dst[out++] = 0;
    }
    return out;
}

/* Receiver: feed bytes one at a time; a complete, CRC-checked frame lands in `frame`
 * (id, seq, payload; frame_len counts them) and omz_rx_byte returns 1. */
typedef struct {
    uint8_t buf[OMZ_MAX_FRAME];
    uint8_t len;
    uint8_t overflow;
    uint8_t frame[OMZ_MAX_FRAME];
    uint8_t frame_len;
    uint16_t frames;
    uint16_t crc_errors;
    uint16_t bad_frames; /* malformed COBS, too short, too long */
} omz_rx_t;

static inline uint8_t omz_rx_byte(omz_rx_t *rx, uint8_t b) {
    if (b != 0) {
        if (rx->len < OMZ_MAX_FRAME) {
            rx->buf[rx->len++] = b;
        } else {
            rx->overflow = 1;
        }
        return 0;
    }
    uint8_t len = rx->len, overflow = rx->overflow;
    rx->len = 0;
    rx->overflow = 0;
    if (len == 0) return 0; /* back-to-back delimiters */
    if (overflow) {
        rx->bad_frames++;
        return 0;
    }
    int16_t n = omz_cobs_decode(rx->buf, len, rx->frame);
    if (n < OMZ_HEADER_SIZE + OMZ_CRC_SIZE) {
        rx->bad_frames++;
        return 0;
    }
    uint16_t crc = (uint16_t)(rx->frame[n - 2] | ((uint16_t)rx->frame[n - 1] << 8));
    if (omz_crc16(rx->frame, (uint8_t)(n - 2)) != crc) {
        rx->crc_errors++;
        return 0;
    }
    rx->frame_len = (uint8_t)(n - 2);
    rx->frames++;
    return 1;
}

/* Build a wire frame into out (OMZ_WIRE_MAX bytes); returns its length. */
static inline uint8_t omz_build_frame(uint8_t id, uint8_t seq, const uint8_t *payload, uint8_t n, uint8_t *out) {
    uint8_t raw[OMZ_RAW_MAX];
    raw[0] = id;
    raw[1] = seq;
    memcpy(raw + OMZ_HEADER_SIZE, payload, n);
    uint16_t crc = omz_crc16(raw, (uint8_t)(n + OMZ_HEADER_SIZE));
    raw[n + OMZ_HEADER_SIZE] = (uint8_t)crc;
    raw[n + OMZ_HEADER_SIZE + 1] = (uint8_t)(crc >> 8);
    out[0] = 0;
    uint8_t m = omz_cobs_encode(raw, (uint8_t)(n + OMZ_HEADER_SIZE + OMZ_CRC_SIZE), out + 1);
    out[m + 1] = 0;
    return (uint8_t)(m + 2);
}

#endif /* OMNIZEN_LINK_H */
