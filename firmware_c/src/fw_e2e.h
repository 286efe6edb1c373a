/* AUTOSAR E2E profile 2 over the generated message table (hal.codec's Codec.encode and
 * E2EReceiver, rule for rule). */
#ifndef FW_E2E_H
#define FW_E2E_H

#include "fw.h"

#define FW_RX_IGNORED (-1) /* a DBC message addressed to another node: not a drop */
#define FW_RX_DROPPED (-2) /* counted in fw->e2e.dropped */

uint8_t fw_profile2_crc(const uint8_t *payload, size_t len, uint8_t data_id);

/* The message index of an accepted frame, or FW_RX_IGNORED / FW_RX_DROPPED. */
int fw_e2e_receive(fw_t *fw, const fw_frame_t *frame);

/* Frame `msg` with the sender's next AliveCounter in byte 1 (low nibble) and the CRC in byte
 * 0; `pack` has filled data[] with the counter field as given.  Returns the counter to pack. */
uint8_t fw_e2e_next_counter(fw_t *fw, unsigned msg);
void fw_e2e_seal(fw_frame_t *frame, unsigned msg);

#endif
