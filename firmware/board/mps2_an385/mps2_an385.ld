/* Memory of the mps2-an385 board (as QEMU emulates it): SSRAM1 at 0 holds the image (the flash
 * of a real router), SSRAM2/3 at 0x20000000 the data. .data is linked in RAM and loaded in
 * flash, and the reset handler copies it, as on a board with real flash. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
ENTRY(reset_handler)
STACK_SIZE = 8K;
SECTIONS
{
    .text : { KEEP(*(.vectors)) *(.text*) *(.rodata*) . = ALIGN(4); } > FLASH
    .data : { __data_start = .; *(.data*) . = ALIGN(4); __data_end = .; } > RAM AT > FLASH
    __data_load = LOADADDR(.data);
    .bss (NOLOAD) : { __bss_start = .; *(.bss*) *(COMMON) . = ALIGN(4); __bss_end = .; } > RAM
    .stack (NOLOAD) : { . = ALIGN(8); __stack_bottom = .; . += STACK_SIZE; __stack_top = .; } > RAM
    /DISCARD/ : { *(.ARM.exidx*) *(.comment) }
}
