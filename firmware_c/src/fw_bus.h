/* The firmware's hardware role on the bus (hal/firmware_io.py FirmwareBus with the flexrig
 * driver profile, hal/drivers/flexrig.py): frames in -> sensor ports, requests, Inputs;
 * Command -> TorqueCommand every tick and the status messages on their DBC cycle. */
#ifndef FW_BUS_H
#define FW_BUS_H

#include "fw.h"

void fw_bus_init(fw_t *fw);
void fw_bus_read(fw_t *fw, fw_time_t t, const fw_frame_t *rx, size_t n_rx);
size_t fw_bus_write(fw_t *fw, fw_time_t t, fw_frame_t *tx, size_t max_tx);

#endif
