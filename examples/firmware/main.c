/* main.c - vdt_firmware_plan: the C example of the firmware planner's C API (vdt_firmware.h). It
 * plans one scene and prints the plan. Without arguments the scene is the compiled-in sample
 * (sample_scene.h: the vdt_demo scene); --bev and --answer plan another one.
 *
 *   vdt_firmware_plan                        the sample scene
 *   vdt_firmware_plan --bev grid.npy --answer answer.txt --speed 12.6
 *   vdt_firmware_plan --hex                  the plan as C99 hex floats (exact), for comparisons */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "sample_scene.h"
#include "vdt_firmware.h"

static const char* const kHelp =
    "usage: vdt_firmware_plan [--bev GRID.npy --answer ANSWER.txt [--speed M_PER_S]] [--hex]\n"
    "\n"
    "Plans one scene with the firmware planner (the shipped model sim_planner, weights compiled in,\n"
    "no heap) through its C API, and prints the 6 waypoints (x forward, y left, metres, 0.5 s apart).\n"
    "Without --bev and --answer it plans the compiled-in sample scene (vdt_demo's, seed 1000174).\n"
    "\n"
    "  --bev FILE     the BEV grid, .npy float32 (8, 50, 50), C order (vdt_demo --write-inputs)\n"
    "  --answer FILE  the VLM's answer text (docs/vlm_format.md)\n"
    "  --speed V      the ego speed in m/s, for the constant-velocity fallback (default 0)\n"
    "  --hex          print the waypoints as hex floats, exactly\n"
    "  --repeat N     plan N more times and print the median time per plan\n"
    "  --allocate     (vdt_firmware_nomalloc only) call malloc, which its wrapping refuses\n"
    "Exit status: 0 planned, 1 planned from the fallback (the answer did not parse), 2 error.\n";

#ifdef VDT_FW_NO_FILES
void vdt_fw_nomalloc_arm(void);
#endif

static float bev[VDT_FW_BEV_SIZE];
static char answer[16384];

#ifndef VDT_FW_NO_FILES
/* Reads a .npy float32 array of VDT_FW_BEV_SIZE values in C order into bev. */
static int read_bev(const char* path) {
  unsigned char head[10];
  char header[1024];
  size_t header_len;
  FILE* f = fopen(path, "rb");
  if (f == NULL) return fprintf(stderr, "vdt_firmware_plan: cannot open '%s'\n", path), 0;
  if (fread(head, 1, 10, f) != 10 || memcmp(head, "\x93NUMPY", 6) != 0 || head[6] != 1) {
    fclose(f);
    return fprintf(stderr, "vdt_firmware_plan: '%s' is not a version 1 .npy file\n", path), 0;
  }
  header_len = (size_t)head[8] | ((size_t)head[9] << 8);
  if (header_len >= sizeof header || fread(header, 1, header_len, f) != header_len) {
    fclose(f);
    return fprintf(stderr, "vdt_firmware_plan: '%s': truncated or oversized .npy header\n", path), 0;
  }
  header[header_len] = '\0';
  while (header_len > 0 && (header[header_len - 1] == ' ' || header[header_len - 1] == '\n')) header[--header_len] = '\0';
  if (strstr(header, "'descr': '<f4'") == NULL || strstr(header, "'fortran_order': False") == NULL ||
      strstr(header, "'shape': (8, 50, 50)") == NULL) {
    fclose(f);
    return fprintf(stderr, "vdt_firmware_plan: '%s' is not float32 (8, 50, 50) in C order: %s\n", path, header), 0;
  }
  if (fread(bev, sizeof bev[0], VDT_FW_BEV_SIZE, f) != VDT_FW_BEV_SIZE) {
    fclose(f);
    return fprintf(stderr, "vdt_firmware_plan: '%s': truncated data\n", path), 0;
  }
  fclose(f);
  return 1;
}

static size_t read_answer(const char* path) {
  size_t n;
  FILE* f = fopen(path, "rb");
  if (f == NULL) return fprintf(stderr, "vdt_firmware_plan: cannot open '%s'\n", path), (size_t)-1;
  n = fread(answer, 1, sizeof answer, f);
  if (n == sizeof answer) n = (size_t)-1, fprintf(stderr, "vdt_firmware_plan: '%s' is over 16 KiB\n", path);
  fclose(f);
  return n;
}
#endif

int main(int argc, char** argv) {
  static char out_buffer[4096]; /* stdout's buffer: printing allocates nothing */
  const char* bev_path = NULL;
  const char* answer_path = NULL;
  float speed = vdt_fw_sample_ego_speed;
  size_t answer_size = sizeof vdt_fw_sample_answer - 1;
  int hex = 0, i, rc;
  long repeat = 0;
  char message[VDT_FW_MESSAGE_CAPACITY];
  float plan[2 * VDT_FW_WAYPOINTS];
#ifdef VDT_FW_NO_FILES
  vdt_fw_nomalloc_arm(); /* nomalloc.c: from here on, any allocation ends the program */
#endif
  setvbuf(stdout, out_buffer, _IOFBF, sizeof out_buffer);
  for (i = 1; i < argc; ++i) {
    if (strcmp(argv[i], "--help") == 0 || strcmp(argv[i], "-h") == 0) return fputs(kHelp, stdout), 0;
    if (strcmp(argv[i], "--hex") == 0) {
      hex = 1;
#ifdef VDT_FW_NO_FILES
    } else if (strcmp(argv[i], "--allocate") == 0) { /* the test that the wrapping is in force */
      void* volatile p = malloc(16); /* volatile: a malloc/free pair would be optimised away */
      free(p);
#endif
    } else if (i + 1 < argc && strcmp(argv[i], "--bev") == 0) {
      bev_path = argv[++i];
    } else if (i + 1 < argc && strcmp(argv[i], "--answer") == 0) {
      answer_path = argv[++i];
    } else if (i + 1 < argc && strcmp(argv[i], "--repeat") == 0) {
      char* end;
      repeat = strtol(argv[++i], &end, 10);
      if (*end != '\0' || repeat < 0 || repeat > 100000) return fprintf(stderr, "vdt_firmware_plan: --repeat takes 0..100000, not '%s'\n", argv[i]), 2;
    } else if (i + 1 < argc && strcmp(argv[i], "--speed") == 0) {
      char* end;
      speed = strtof(argv[++i], &end);
      if (*end != '\0' || !isfinite(speed)) return fprintf(stderr, "vdt_firmware_plan: --speed takes metres per second, not '%s'\n", argv[i]), 2;
    } else {
      return fprintf(stderr, "vdt_firmware_plan: unknown or incomplete option '%s' (see --help)\n", argv[i]), 2;
    }
  }
  if ((bev_path == NULL) != (answer_path == NULL)) return fputs("vdt_firmware_plan: --bev and --answer go together\n", stderr), 2;
  if (bev_path != NULL) {
#ifdef VDT_FW_NO_FILES
    return fputs("vdt_firmware_plan: this build plans the compiled-in scene only (reading files allocates)\n", stderr), 2;
#else
    if (!read_bev(bev_path)) return 2;
    answer_size = read_answer(answer_path);
    if (answer_size == (size_t)-1) return 2;
#endif
  } else {
    memcpy(bev, vdt_fw_sample_bev, sizeof bev);
    memcpy(answer, vdt_fw_sample_answer, answer_size);
  }
  if (vdt_fw_init(message, sizeof message) != VDT_FW_OK) return fprintf(stderr, "vdt_firmware_plan: init: %s\n", message), 2;
  rc = vdt_fw_plan(bev, VDT_FW_BEV_SIZE, answer, answer_size, speed, plan, 2 * VDT_FW_WAYPOINTS, message, sizeof message);
  if (rc == VDT_FW_ERROR) return fprintf(stderr, "vdt_firmware_plan: %s\n", message), 2;
  if (rc == VDT_FW_FALLBACK) fprintf(stderr, "vdt_firmware_plan: the answer did not parse (%s): planned from constant velocity\n", message);
  printf("plan (x forward, y left, metres):\n");
  for (i = 0; i < VDT_FW_WAYPOINTS; ++i) {
    if (hex) {
      printf("  %.1f s  %a %a\n", 0.5 * (i + 1), (double)plan[2 * i], (double)plan[2 * i + 1]);
    } else {
      printf("  %.1f s  %8.3f %8.3f\n", 0.5 * (i + 1), (double)plan[2 * i], (double)plan[2 * i + 1]);
    }
  }
  if (repeat > 0) {
    static double ms[100000];
    long r, j;
    for (r = 0; r < repeat; ++r) {
      struct timespec t0, t1;
      timespec_get(&t0, TIME_UTC);
      vdt_fw_plan(bev, VDT_FW_BEV_SIZE, answer, answer_size, speed, plan, 2 * VDT_FW_WAYPOINTS, message, sizeof message);
      timespec_get(&t1, TIME_UTC);
      ms[r] = (double)(t1.tv_sec - t0.tv_sec) * 1e3 + (double)(t1.tv_nsec - t0.tv_nsec) * 1e-6;
      for (j = r; j > 0 && ms[j - 1] > ms[j]; --j) { /* insertion sort: the median at the end */
        double t = ms[j];
        ms[j] = ms[j - 1];
        ms[j - 1] = t;
      }
    }
    printf("%ld plans: median %.3f ms a plan\n", repeat, ms[repeat / 2]);
  }
  fflush(stdout);
  return rc == VDT_FW_FALLBACK ? 1 : 0;
}
