#include "fw_e2e.h"

uint8_t fw_profile2_crc(const uint8_t *payload, size_t len, uint8_t data_id)
{
    uint8_t crc = 0xffu;
    for (size_t i = 1u; i < len; i++) {
        crc = fwg_crc8h2f[crc ^ payload[i]];
    }
    return (uint8_t)(fwg_crc8h2f[crc ^ data_id] ^ 0xffu);
}

static int find_message(uint32_t id)
{
    /* binary search of the ID-sorted generated table */
    unsigned lo = 0u, hi = FWG_N_MESSAGES;
    while (lo < hi) {
        unsigned mid = (lo + hi) / 2u;
        if (fwg_messages[mid].id == id) {
            return (int)mid;
        }
        if (fwg_messages[mid].id < id) {
            lo = mid + 1u;
        } else {
            hi = mid;
        }
    }
    return -1;
}

static int drop(fw_t *fw, unsigned why)
{
    fw->e2e.dropped[why]++;
    return FW_RX_DROPPED;
}

int fw_e2e_receive(fw_t *fw, const fw_frame_t *frame)
{
    fw->e2e.received++;
    if (frame->flags & FW_FRAME_ERROR) {
        return drop(fw, FWG_DROP_ERROR_FRAME); /* its ID carries error classes, not a message */
    }
    int m = (frame->flags & FW_FRAME_EXTENDED) ? -1 : find_message(frame->id);
    if (m < 0) {
        return drop(fw, FWG_DROP_UNKNOWN_ID);
    }
    const fwg_message_t *spec = &fwg_messages[m];
    if (!spec->to_firmware) {
        fw->e2e.ignored++;
        return FW_RX_IGNORED;
    }
    /* acted on only in the format its message is defined in: a data frame, classic or FD */
    if (frame->flags & FW_FRAME_REMOTE) {
        return drop(fw, FWG_DROP_REMOTE_FRAME);
    }
    if (((frame->flags & FW_FRAME_FD) != 0u) != (spec->is_fd != 0u)) {
        return drop(fw, FWG_DROP_WRONG_FORMAT);
    }
    if (frame->len != spec->length) {
        return drop(fw, FWG_DROP_WRONG_LENGTH);
    }
    if (spec->e2e) {
        if (frame->data[0] != fw_profile2_crc(frame->data, frame->len, spec->data_id)) {
            return drop(fw, FWG_DROP_BAD_CRC);
        }
        uint8_t counter = frame->data[1] & 0x0fu;
        bool had = fw->rx_has_last[m];
        uint8_t last = fw->rx_last[m];
        fw->rx_last[m] = counter; /* resynchronise on every frame whose CRC holds */
        fw->rx_has_last[m] = true;
        if (had) {
            uint8_t delta = (uint8_t)((counter - last) & 0x0fu);
            if (delta == 0u) {
                return drop(fw, FWG_DROP_REPEATED);
            }
            if (delta > spec->max_delta) {
                return drop(fw, FWG_DROP_COUNTER_JUMP);
            }
            fw->e2e.lost += (uint32_t)(delta - 1u);
        }
    }
    fw->e2e.accepted++;
    return m;
}

uint8_t fw_e2e_next_counter(fw_t *fw, unsigned msg)
{
    uint8_t c = fw->tx_counter[msg];
    fw->tx_counter[msg] = (uint8_t)((c + 1u) & 0x0fu);
    return c;
}

void fw_e2e_seal(fw_frame_t *frame, unsigned msg)
{
    frame->id = fwg_messages[msg].id;
    frame->len = fwg_messages[msg].length;
    frame->flags = 0u;
    frame->data[0] = fw_profile2_crc(frame->data, frame->len, fwg_messages[msg].data_id);
}
