/* vdt_firmware.h - the C API of the firmware planner (examples/firmware/firmware.cpp): the shipped
 * model sim_planner (models/MODEL_CARD.md) with its weights compiled in, every buffer in static
 * storage, no heap, no exceptions, no RTTI, no stdio. C89-compatible; one caller at a time.
 *
 *   char msg[VDT_FW_MESSAGE_CAPACITY];
 *   float plan[2 * VDT_FW_WAYPOINTS];
 *   if (vdt_fw_init(msg, sizeof msg) != VDT_FW_OK) fail(msg);
 *   int rc = vdt_fw_plan(bev, VDT_FW_BEV_SIZE, answer, answer_len, speed, plan, 2 * VDT_FW_WAYPOINTS,
 *                        msg, sizeof msg);
 *
 * The BEV grid is (VDT_FW_BEV_CHANNELS, VDT_FW_BEV_NX, VDT_FW_BEV_NY) floats, C order, in the
 * synthetic benchmark's coarse grid (docs/sim.md: 2 m cells, x forward, y left, the ego at the
 * centre); the answer is the VLM's text (docs/vlm_format.md). The plan is VDT_FW_WAYPOINTS (x, y)
 * pairs in metres, ego frame, at 0.5 s steps. */
#ifndef VDT_FIRMWARE_H
#define VDT_FIRMWARE_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#define VDT_FW_WAYPOINTS 6
#define VDT_FW_BEV_CHANNELS 8
#define VDT_FW_BEV_NX 50
#define VDT_FW_BEV_NY 50
#define VDT_FW_BEV_SIZE (VDT_FW_BEV_CHANNELS * VDT_FW_BEV_NX * VDT_FW_BEV_NY)
#define VDT_FW_MESSAGE_CAPACITY 192 /* vdt::Status's message capacity */

/* Return codes. VDT_FW_FALLBACK: the answer did not parse (the message says where); the plan
 * was made from a constant-velocity proposal at ego_speed with no detections, as the model was
 * trained for broken answers. */
#define VDT_FW_OK 0
#define VDT_FW_FALLBACK 1
#define VDT_FW_ERROR (-1)

/* Binds the compiled-in weights in place (no copy) and prepares the schedules. Call once. */
int vdt_fw_init(char* message, size_t message_capacity);

/* One plan. bev_size and waypoints_size are element counts (VDT_FW_BEV_SIZE, 2 * VDT_FW_WAYPOINTS);
 * ego_speed is in m/s. On VDT_FW_ERROR the message names what is wrong (a NaN in the grid, a
 * size, init not called) and waypoints are unchanged. message may be NULL. */
int vdt_fw_plan(const float* bev, size_t bev_size, const char* answer, size_t answer_size, float ego_speed,
                float* waypoints, size_t waypoints_size, char* message, size_t message_capacity);

#ifdef __cplusplus
}
#endif

#endif /* VDT_FIRMWARE_H */
