/* nomalloc.c - every allocation function of the C and C++ runtimes, wrapped to abort
 * (vdt_firmware_nomalloc links statically with -Wl,--wrap=<each>, so the C library's own calls are
 * wrapped too): the program fails with the function's name if anything allocates once armed.
 * The C and C++ runtimes allocate while they start (glibc's _dl_non_dynamic_init, libstdc++'s
 * emergency exception pool), so the wrappers pass through to the real functions until main arms
 * them (vdt_fw_nomalloc_arm, its first statement): from then on nothing may allocate. */
#include <stddef.h>
#include <stdlib.h>
#include <unistd.h>

__attribute__((noreturn)) static void refuse(const char* what, size_t n) {
  (void)!write(2, "vdt_firmware_nomalloc: allocation by ", 37);
  (void)!write(2, what, n);
  (void)!write(2, "\n", 1);
  _exit(134);
}
static int armed;
void vdt_fw_nomalloc_arm(void);
void vdt_fw_nomalloc_arm(void) { armed = 1; }
/* Each wrapper forwards to the real function until armed, then refuses. */
#define WRAP(ret, name, params, args, label)      \
  ret __real_##name params;                       \
  ret __wrap_##name params {                      \
    if (!armed) return __real_##name args;        \
    refuse(label, sizeof label - 1);              \
  }
#define WRAP_FREE(name, params, args, ptr, label) \
  void __real_##name params;                      \
  void __wrap_##name params {                     \
    if (!armed) __real_##name args;               \
    else if ((ptr) != NULL) refuse(label, sizeof label - 1); \
  }

WRAP(void*, malloc, (size_t n), (n), "malloc")
WRAP(void*, calloc, (size_t a, size_t b), (a, b), "calloc")
WRAP(void*, realloc, (void* p, size_t n), (p, n), "realloc")
WRAP(void*, aligned_alloc, (size_t a, size_t n), (a, n), "aligned_alloc")
WRAP(int, posix_memalign, (void** p, size_t a, size_t n), (p, a, n), "posix_memalign")
WRAP(void*, memalign, (size_t a, size_t n), (a, n), "memalign")
WRAP(void*, valloc, (size_t n), (n), "valloc")
WRAP_FREE(free, (void* p), (p), p, "free")
/* operator new / new[] (plain, nothrow, aligned) and delete / delete[] (plain, sized, aligned). */
WRAP(void*, _Znwm, (size_t n), (n), "operator new")
WRAP(void*, _Znam, (size_t n), (n), "operator new[]")
WRAP(void*, _ZnwmRKSt9nothrow_t, (size_t n, const void* t), (n, t), "operator new (nothrow)")
WRAP(void*, _ZnamRKSt9nothrow_t, (size_t n, const void* t), (n, t), "operator new[] (nothrow)")
WRAP(void*, _ZnwmSt11align_val_t, (size_t n, size_t a), (n, a), "operator new (aligned)")
WRAP(void*, _ZnamSt11align_val_t, (size_t n, size_t a), (n, a), "operator new[] (aligned)")
WRAP_FREE(_ZdlPv, (void* p), (p), p, "operator delete")
WRAP_FREE(_ZdaPv, (void* p), (p), p, "operator delete[]")
WRAP_FREE(_ZdlPvm, (void* p, size_t n), (p, n), p, "operator delete (sized)")
WRAP_FREE(_ZdaPvm, (void* p, size_t n), (p, n), p, "operator delete[] (sized)")
WRAP_FREE(_ZdlPvSt11align_val_t, (void* p, size_t a), (p, a), p, "operator delete (aligned)")
WRAP_FREE(_ZdaPvSt11align_val_t, (void* p, size_t a), (p, a), p, "operator delete[] (aligned)")
