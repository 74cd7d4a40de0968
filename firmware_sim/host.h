/*
 * The host "board support" of the simulated firmware (POSIX): a
 * pseudo-terminal as the UART, CLOCK_MONOTONIC as the timer, SIGTERM and
 * SIGINT as the power switch, and small helpers for the command lines and
 * trace files. Only the *_main.c programs use it; the device logic sees the
 * fw_hal table alone.
 */
#ifndef FW_HOST_H
#define FW_HOST_H

#include <stdio.h>

#include "fw_hal.h"

typedef struct {
    int master;              /* our end of the pty (non-blocking) */
    int slave;               /* held open so the port survives clients coming and going */
    char path[256];          /* the end a host opens, /dev/pts/N */
    unsigned char rx[4096];  /* bytes read, not yet handed to the firmware */
    size_t rx_len, rx_at;
    unsigned long tx_dropped;
    uint16_t pulse[64];      /* last pulse per PWM channel, as the outputs saw it */
    unsigned long pwm_writes;
    const uint8_t *led;      /* last image shown */
    uint16_t led_w, led_h;
    void (*on_led)(void *user, const uint8_t *rgb, uint16_t w, uint16_t h);
    void *user;
} host_port;

/* What cfmakeraw() does, in POSIX terms: 8N1 at 115200, bytes through
 * untouched; read() returns after vmin bytes (0: at once). 0 or -1. */
int host_tty_raw(int fd, int vmin);

/* Open a pty in raw mode; 0 or -1 (errno set). */
int host_pty_open(host_port *p);
void host_pty_close(host_port *p);

/* The HAL over this port. */
void host_hal(host_port *p, fw_hal *hal);

/* Wait up to timeout_ms for bytes and read what is there. */
void host_wait(host_port *p, int timeout_ms);

uint64_t host_now_us(void);

/* SIGTERM / SIGINT ask the main loop to stop. */
void host_signals(void);
int host_stopping(void);

/* The main loop of a simulated board: step(dev) after each wait for bytes,
 * row(dev, p, trace, t) every trace_ms (and once at the end) when trace is not
 * NULL, until a signal or, when duration_s > 0, that many seconds. */
void host_run(host_port *p, void *dev, void (*step)(void *dev),
              void (*row)(void *dev, const host_port *p, FILE *trace, double t_s),
              FILE *trace, double trace_ms, double duration_s);

/* "--name value" parsing: a number in [lo, hi], or a message and exit(2). */
double host_num(const char *opt, const char *value, double lo, double hi);

#endif
