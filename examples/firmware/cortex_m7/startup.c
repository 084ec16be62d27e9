/* startup.c - the Cortex-M7 image around the firmware planner: the vector table, the reset handler
 * (.data copied from flash, .bss zeroed, static constructors run) and main, which plans the
 * compiled-in sample scene once and leaves the plan in `vdt_fw_last_plan` for a debugger.
 * No C library I/O: nothing here is hosted. The memory map is cortex_m7.ld's. */
#include <stddef.h>
#include <stdint.h>

#include "../sample_scene.h"
#include "../vdt_firmware.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _sbss_sram123, _ebss_sram123, _sbss_dtcm, _ebss_dtcm, _estack;
typedef void (*init_fn)(void);
extern init_fn __preinit_array_start[], __preinit_array_end[], __init_array_start[], __init_array_end[];
int main(void);

/* Faults and newlib's abort() (which would raise a signal, and newlib allocates its signal table)
 * end here: a real board would log and reset. */
__attribute__((noreturn)) void vdt_fw_fault(void);
void vdt_fw_fault(void) {
  for (;;) {
  }
}
void abort(void) { vdt_fw_fault(); }

static void zero(uint32_t* begin, uint32_t* end) {
  while (begin < end) *begin++ = 0;
}

void Reset_Handler(void) {
  const uint32_t* src = &_sidata;
  for (uint32_t* dst = &_sdata; dst < &_edata;) *dst++ = *src++;
  zero(&_sbss, &_ebss);
  zero(&_sbss_sram123, &_ebss_sram123);
  zero(&_sbss_dtcm, &_ebss_dtcm);
  /* Static constructors (the C++ objects of firmware.cpp), as newlib's __libc_init_array would. */
  for (init_fn* f = __preinit_array_start; f < __preinit_array_end; ++f) (*f)();
  for (init_fn* f = __init_array_start; f < __init_array_end; ++f) (*f)();
  (void)main();
  vdt_fw_fault();
}

/* The first 16 entries of the Armv7-M vector table (the initial stack pointer, then handlers); the
 * vendor's interrupts would follow. */
typedef union {
  uint32_t* stack;
  void (*handler)(void);
} vector_t;
__attribute__((section(".isr_vector"), used)) static const vector_t vectors[16] = {
    {.stack = &_estack},       {.handler = Reset_Handler}, {.handler = vdt_fw_fault}, {.handler = vdt_fw_fault},
    {.handler = vdt_fw_fault}, {.handler = vdt_fw_fault},  {.handler = vdt_fw_fault}, {.stack = 0},
    {.stack = 0},              {.stack = 0},               {.stack = 0},              {.handler = vdt_fw_fault},
    {.handler = vdt_fw_fault}, {.stack = 0},               {.handler = vdt_fw_fault}, {.handler = vdt_fw_fault}};

/* The camera pipeline's output would land here each frame (DMA from the perception core). */
static float bev[VDT_FW_BEV_SIZE];
volatile float vdt_fw_last_plan[2 * VDT_FW_WAYPOINTS];
volatile int vdt_fw_last_status;

int main(void) {
  char message[VDT_FW_MESSAGE_CAPACITY];
  float plan[2 * VDT_FW_WAYPOINTS];
  size_t i;
  if (vdt_fw_init(message, sizeof message) != VDT_FW_OK) vdt_fw_fault();
  for (i = 0; i < VDT_FW_BEV_SIZE; ++i) bev[i] = vdt_fw_sample_bev[i];
  vdt_fw_last_status = vdt_fw_plan(bev, VDT_FW_BEV_SIZE, vdt_fw_sample_answer, sizeof vdt_fw_sample_answer - 1,
                                   vdt_fw_sample_ego_speed, plan, 2 * VDT_FW_WAYPOINTS, message, sizeof message);
  for (i = 0; i < 2 * VDT_FW_WAYPOINTS; ++i) vdt_fw_last_plan[i] = plan[i];
  for (;;) {
  }
}
