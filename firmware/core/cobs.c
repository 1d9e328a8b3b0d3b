#include "cobs.h"

size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t code_at = 0; /* where the current block's code byte goes */
    size_t o = 1;
    uint8_t code = 1; /* 1 + bytes in the current block */
    for (size_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
            continue;
        }
        out[o++] = in[i];
        if (++code == 0xFF) { /* a full block of 254: no implied zero after it */
            out[code_at] = code;
            code = 1;
            if (i + 1 == n)
                return o; /* data ends on a full block: no trailing code byte */
            code_at = o++;
        }
    }
    out[code_at] = code;
    return o;
}

int cobs_decode(const uint8_t *in, size_t n, uint8_t *out)
{
    if (n == 0)
        return -1;
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0)
            return -1;
        size_t end = i + code;
        if (end > n)
            return -1; /* block runs past the frame */
        for (size_t j = i + 1; j < end; j++) {
            if (in[j] == 0)
                return -1;
            out[o++] = in[j];
        }
        i = end;
        if (code != 0xFF && i < n)
            out[o++] = 0;
    }
    return (int)o;
}
