/* Random-frame harness of the generated frame C (run under ASan + UBSan by test_can_fuzz.py).
 *
 * Input: records of 13 bytes (u32 id little-endian, u8 dlc 0..15, 8 data bytes; dlc > 8 is
 * passed as is, the data buffer stays 8 bytes + the harness's guard). For every record the E2E
 * check of the frame's message is run with that message's receive state (one state per message,
 * in file order), unpack is run on every frame, and an accepted frame is unpacked, re-packed and
 * must reproduce its bytes. Output: one verdict byte per record (0xFF: ID not checked).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "susp_can.h"

int main(int argc, char **argv)
{
    FILE *in;
    FILE *out;
    unsigned char rec[13];
    susp_can_e2e_rx_t rx[3];
    unsigned long n = 0;
    int i;
    if (argc != 3) {
        return 2;
    }
    in = fopen(argv[1], "rb");
    out = fopen(argv[2], "wb");
    if (in == NULL || out == NULL) {
        return 2;
    }
    for (i = 0; i < 3; ++i) {
        susp_can_e2e_rx_init(&rx[i], (uint8_t)SUSP_CAN_MAX_DELTA_COUNTER);
    }
    while (fread(rec, 1, sizeof rec, in) == sizeof rec) {
        uint32_t id = (uint32_t)rec[0] | ((uint32_t)rec[1] << 8) | ((uint32_t)rec[2] << 16) | ((uint32_t)rec[3] << 24);
        size_t dlc = rec[4];
        /* exactly dlc bytes (at most 8) on the heap, so ASan sees any read beyond them */
        size_t have = dlc < 8u ? dlc : 8u;
        uint8_t *data = (uint8_t *)malloc(have > 0u ? have : 1u);
        uint8_t again[8];
        unsigned char verdict = 0xFFu;
        if (data == NULL) {
            return 3;
        }
        memcpy(data, rec + 5, have);
        if (id == SUSP_CAN_SUSP_SENSOR_ID) {
            susp_can_susp_sensor_t f;
            verdict = (unsigned char)susp_can_susp_sensor_check(&rx[0], data, dlc);
            if (susp_can_susp_sensor_unpack(&f, data, dlc) == 0 && SUSP_CAN_RX_ACCEPTED(verdict)) {
                if (susp_can_susp_sensor_pack(again, sizeof again, &f) != (int)dlc || memcmp(again, data, dlc) != 0) {
                    fprintf(stderr, "sensor round trip differs at record %lu\n", n);
                    return 4;
                }
            }
        } else if (id == SUSP_CAN_MOTOR_COMMAND_ID) {
            susp_can_motor_command_t f;
            verdict = (unsigned char)susp_can_motor_command_check(&rx[1], data, dlc);
            if (susp_can_motor_command_unpack(&f, data, dlc) == 0 && SUSP_CAN_RX_ACCEPTED(verdict)) {
                if (susp_can_motor_command_pack(again, sizeof again, &f) != (int)dlc || memcmp(again, data, dlc) != 0) {
                    fprintf(stderr, "command round trip differs at record %lu\n", n);
                    return 4;
                }
            }
        } else if (id == SUSP_CAN_MOTOR_STATUS_ID) {
            susp_can_motor_status_t f;
            verdict = (unsigned char)susp_can_motor_status_check(&rx[2], data, dlc);
            if (susp_can_motor_status_unpack(&f, data, dlc) == 0 && SUSP_CAN_RX_ACCEPTED(verdict)) {
                if (susp_can_motor_status_pack(again, sizeof again, &f) != (int)dlc || memcmp(again, data, dlc) != 0) {
                    fprintf(stderr, "status round trip differs at record %lu\n", n);
                    return 4;
                }
            }
        } else {
            (void)susp_can_is_known_id(id);
        }
        free(data);
        fputc(verdict, out);
        ++n;
    }
    fclose(in);
    fclose(out);
    printf("%lu\n", n);
    return 0;
}
