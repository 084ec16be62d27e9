/* negative.c - an image that links what the firmware must not (malloc, printf): check_image.py must
 * name both (ctest firmware.m7_check_catches), so a check that passes the real image can fail. */
#include <stdio.h>
#include <stdlib.h>

void Reset_Handler(void);
void Reset_Handler(void) {
  char* p = malloc(16);
  printf("%p\n", (void*)p);
  for (;;) {
  }
}

char end; /* libnosys's _sbrk starts its heap at `end`, which the real image never needs */
