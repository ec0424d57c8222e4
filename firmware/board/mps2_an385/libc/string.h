/* The freestanding board links no C library: these are the string functions the firmware and
 * the native core call, defined in startup.c. */
#ifndef FW_LIBC_STRING_H
#define FW_LIBC_STRING_H
#include <stddef.h>
void *memcpy(void *d, const void *s, size_t n);
void *memmove(void *d, const void *s, size_t n);
void *memset(void *d, int c, size_t n);
void *memchr(const void *s, int c, size_t n);
size_t strlen(const char *s);
#endif
