/* QEMU mps2-an500 (Cortex-M7): code in flash, data in SRAM (see ../../shared NOTES). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
