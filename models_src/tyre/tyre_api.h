/* Visibility of the tyre's pure-C units (road.c, force_law.c): their symbols stay inside the FMU's
 * shared library even in a foreign build without -fvisibility=hidden; the standalone test builds
 * (tests/conftest.py tyre_unit) define TYRE_API empty to export them. */
#ifndef TYRE_API_H
#define TYRE_API_H

#ifndef TYRE_API
#if defined(__GNUC__)
#define TYRE_API __attribute__((visibility("hidden")))
#else
#define TYRE_API
#endif
#endif

#endif
