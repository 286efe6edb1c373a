/* ARM semihosting (the debug channel QEMU serves with -semihosting): files on the host, exit. */
#ifndef SEMIHOST_H
#define SEMIHOST_H

#include <stddef.h>
#include <stdint.h>

int sh_open(const char *path, int mode); /* mode 0: "rb", 4: "wb" */
int sh_read(int fd, void *buf, size_t n); /* bytes NOT read (0: all) */
int sh_write(int fd, const void *buf, size_t n);
void sh_close(int fd);
void sh_exit(int code) __attribute__((noreturn));

#endif
