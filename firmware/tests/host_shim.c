/* The router logic built for the host, for the tests: a shared library that Python loads with
 * ctypes to drive sl_router with a simulated clock, beside protocol/device_session.py and the
 * fixed-point filter's Python twin. Only the size of the router is missing from the API. */
#include "fw/router.h"

size_t fw_router_size(void);
size_t fw_router_size(void)
{
    return sizeof(sl_router);
}

/* the counters, for the tests that check drops and recoveries */
const fw_counters *fw_router_counters(const sl_router *r);
const fw_counters *fw_router_counters(const sl_router *r)
{
    return &r->counters;
}

/* which magnetometers the router holds calibrated (what its filter reads), FW_SLOTS of them */
const uint8_t *fw_router_mag_calibrated(const sl_router *r);
const uint8_t *fw_router_mag_calibrated(const sl_router *r)
{
    return r->mag_calibrated;
}
