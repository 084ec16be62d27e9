/* cortex_m7.ld - an STM32H7-class Cortex-M7: 2 MB of internal flash, 1 MB of SRAM in four blocks
 * (DTCM 128 KB, AXI SRAM 512 KB, SRAM1-3 288 KB, SRAM4 64 KB), nothing external. The weights are
 * read-only data and stay in FLASH: the policy's parameter views point at them. The workspace goes
 * to AXI SRAM, the policy's prepared state and the answer to SRAM1-3, the stack and the camera
 * buffer to DTCM. Sizes: BENCHMARKS.md ("Firmware"). */
ENTRY(Reset_Handler)

MEMORY
{
  FLASH   (rx)  : ORIGIN = 0x08000000, LENGTH = 2048K
  DTCM    (rw)  : ORIGIN = 0x20000000, LENGTH = 128K
  AXISRAM (rw)  : ORIGIN = 0x24000000, LENGTH = 512K
  SRAM123 (rw)  : ORIGIN = 0x30000000, LENGTH = 288K
}

_estack = ORIGIN(DTCM) + LENGTH(DTCM);
_min_stack = 16K;

SECTIONS
{
  .isr_vector : { KEEP(*(.isr_vector)) } > FLASH

  .text : ALIGN(4)
  {
    *(.text .text.*)
    KEEP(*(.init)) KEEP(*(.fini))
  } > FLASH

  /* The compiled-in weights (models/sim_planner_weights.hpp) are part of this. */
  .rodata : ALIGN(64) { *(.rodata .rodata.*) } > FLASH

  .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

  .init_array : ALIGN(4)
  {
    PROVIDE_HIDDEN(__preinit_array_start = .); KEEP(*(.preinit_array)) PROVIDE_HIDDEN(__preinit_array_end = .);
    PROVIDE_HIDDEN(__init_array_start = .); KEEP(*(SORT(.init_array.*))) KEEP(*(.init_array)) PROVIDE_HIDDEN(__init_array_end = .);
    PROVIDE_HIDDEN(__fini_array_start = .); KEEP(*(.fini_array)) PROVIDE_HIDDEN(__fini_array_end = .);
  } > FLASH

  .data : ALIGN(4)
  {
    _sdata = .;
    *(.data .data.*)
    . = ALIGN(4);
    _edata = .;
  } > AXISRAM AT > FLASH
  _sidata = LOADADDR(.data);

  /* Three zero-initialised blocks, each cleared by the reset handler (startup.c). The named
   * objects are placed first, so the generic .bss below does not take them. */
  .bss_sram123 (NOLOAD) : ALIGN(64)
  {
    _sbss_sram123 = .;
    *(.bss.*policy* .bss.*response*)
    . = ALIGN(4);
    _ebss_sram123 = .;
  } > SRAM123
  .bss_dtcm (NOLOAD) : ALIGN(64)
  {
    _sbss_dtcm = .;
    *(.bss.bev)
    . = ALIGN(4);
    _ebss_dtcm = .;
    . = . + _min_stack;  /* the link fails when the stack would not fit */
  } > DTCM

  .bss (NOLOAD) : ALIGN(64)
  {
    _sbss = .;
    *(.bss.*workspace_storage*)
    *(.bss .bss.* COMMON)
    . = ALIGN(4);
    _ebss = .;
  } > AXISRAM
  /DISCARD/ : { *(.ARM.attributes) *(.comment) }
}
