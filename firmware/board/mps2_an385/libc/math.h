/* The one <math.h> facility the native core's message encoders use (isfinite), for the
 * freestanding board that links no C library. */
#ifndef FW_LIBC_MATH_H
#define FW_LIBC_MATH_H
#define isfinite(x) __builtin_isfinite(x)
#endif
