#include "semihost.h"

static int call(int op, const void *arg)
{
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static size_t length(const char *s)
{
    size_t n = 0u;
    while (s[n]) {
        n++;
    }
    return n;
}

int sh_open(const char *path, int mode)
{
    uint32_t block[3] = {(uint32_t)(uintptr_t)path, (uint32_t)mode, (uint32_t)length(path)};
    return call(0x01, block);
}

int sh_read(int fd, void *buf, size_t n)
{
    uint32_t block[3] = {(uint32_t)fd, (uint32_t)(uintptr_t)buf, (uint32_t)n};
    return call(0x06, block);
}

int sh_write(int fd, const void *buf, size_t n)
{
    uint32_t block[3] = {(uint32_t)fd, (uint32_t)(uintptr_t)buf, (uint32_t)n};
    return call(0x05, block);
}

void sh_close(int fd)
{
    uint32_t block[1] = {(uint32_t)fd};
    call(0x02, block);
}

void sh_exit(int code)
{
    uint32_t block[2] = {0x20026u, (uint32_t)code}; /* ADP_Stopped_ApplicationExit, status */
    call(0x20, block);                             /* SYS_EXIT_EXTENDED */
    for (;;) {
    }
}
