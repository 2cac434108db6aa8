/*
 * Linker script of the qemu harness on mps2-an386 (Cortex-M4), memory map as qemu models it
 * (hw/arm/mps2.c; `info mtree`): ZBT SSRAM1, 4 MB at 0x00000000, holds the vector table, code and
 * constants (qemu loads the ELF segments there); ZBT SSRAM2/3, 4 MB at 0x20000000, holds .data, .bss
 * and the stack (growing down from its top).  .data is stored after the code and copied by
 * reset_handler (startup.c).
 */

ENTRY(reset_handler)

MEMORY
{
    SSRAM1 (rx)   : ORIGIN = 0x00000000, LENGTH = 4M
    SSRAM23 (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

_stack_top = ORIGIN(SSRAM23) + LENGTH(SSRAM23);

SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > SSRAM1
    .text : {
        . = ALIGN(4);
        _sctrl_text = .;
        *suspension_ctrl.o(.text .text.*)
        *suspension_sched.o(.text .text.*)
        _ectrl_text = .;
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > SSRAM1
    .ARM.exidx : { *(.ARM.exidx*) } > SSRAM1
    .data : {
        . = ALIGN(4);
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > SSRAM23 AT > SSRAM1
    _sidata = LOADADDR(.data);
    .bss (NOLOAD) : {
        . = ALIGN(4);
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > SSRAM23
}
