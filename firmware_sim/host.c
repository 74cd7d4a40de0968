/* POSIX board support for the simulated firmware (host.h). */
#define _XOPEN_SOURCE 600
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "host.h"

static volatile sig_atomic_t stop_flag;

static void on_signal(int sig)
{
    (void)sig;
    stop_flag = 1;
}

void host_signals(void)
{
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
}

int host_stopping(void)
{
    return stop_flag != 0;
}

uint64_t host_now_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

int host_tty_raw(int fd, int vmin)
{
    struct termios t;
    if (tcgetattr(fd, &t) != 0)
        return -1;
    t.c_iflag &= ~(tcflag_t)(IGNBRK | BRKINT | PARMRK | ISTRIP | INLCR | IGNCR | ICRNL | IXON | IXOFF);
    t.c_oflag &= ~(tcflag_t)OPOST;
    t.c_lflag &= ~(tcflag_t)(ECHO | ECHONL | ICANON | ISIG | IEXTEN);
    t.c_cflag &= ~(tcflag_t)(CSIZE | PARENB);
    t.c_cflag |= CS8 | CLOCAL | CREAD;
    t.c_cc[VMIN] = (cc_t)vmin;
    t.c_cc[VTIME] = 0;
    cfsetispeed(&t, B115200);
    cfsetospeed(&t, B115200);
    return tcsetattr(fd, TCSANOW, &t);
}

int host_pty_open(host_port *p)
{
    const char *name;
    int flags;

    memset(p, 0, sizeof *p);
    p->slave = -1;
    p->master = posix_openpt(O_RDWR | O_NOCTTY);
    if (p->master < 0)
        return -1;
    if (grantpt(p->master) != 0 || unlockpt(p->master) != 0 || (name = ptsname(p->master)) == NULL)
        goto fail;
    strncpy(p->path, name, sizeof p->path - 1);
    p->slave = open(p->path, O_RDWR | O_NOCTTY);
    if (p->slave < 0 || host_tty_raw(p->slave, 1) != 0)
        goto fail;
    flags = fcntl(p->master, F_GETFL);
    if (flags < 0 || fcntl(p->master, F_SETFL, flags | O_NONBLOCK) != 0)
        goto fail;
    return 0;
fail:
    host_pty_close(p);
    return -1;
}

void host_pty_close(host_port *p)
{
    if (p->slave >= 0)
        close(p->slave);
    if (p->master >= 0)
        close(p->master);
    p->slave = p->master = -1;
}

void host_wait(host_port *p, int timeout_ms)
{
    struct pollfd pfd;
    ssize_t n;

    if (p->rx_at == p->rx_len)
        p->rx_at = p->rx_len = 0;
    if (p->rx_len == sizeof p->rx)
        return;
    pfd.fd = p->master;
    pfd.events = POLLIN;
    pfd.revents = 0;
    if (poll(&pfd, 1, timeout_ms) <= 0 || !(pfd.revents & POLLIN))
        return;
    n = read(p->master, p->rx + p->rx_len, sizeof p->rx - p->rx_len);
    if (n > 0)
        p->rx_len += (size_t)n;
}

static uint64_t hal_now(void *ctx)
{
    (void)ctx;
    return host_now_us();
}

static int hal_read(void *ctx, uint8_t *byte)
{
    host_port *p = ctx;
    if (p->rx_at >= p->rx_len)
        return 0;
    *byte = p->rx[p->rx_at++];
    return 1;
}

static void hal_write(void *ctx, const uint8_t *data, size_t n)
{
    host_port *p = ctx;
    while (n > 0) {
        ssize_t w = write(p->master, data, n);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0) { /* nobody reading and the buffer full: a UART would drop it too */
            p->tx_dropped += (unsigned long)n;
            return;
        }
        data += w;
        n -= (size_t)w;
    }
}

static void hal_pwm(void *ctx, unsigned channel, uint16_t pulse_us)
{
    host_port *p = ctx;
    if (channel < sizeof p->pulse / sizeof p->pulse[0])
        p->pulse[channel] = pulse_us;
    p->pwm_writes++;
}

static void hal_led(void *ctx, const uint8_t *rgb, uint16_t w, uint16_t h)
{
    host_port *p = ctx;
    p->led = rgb;
    p->led_w = w;
    p->led_h = h;
    if (p->on_led)
        p->on_led(p->user, rgb, w, h);
}

void host_hal(host_port *p, fw_hal *hal)
{
    hal->ctx = p;
    hal->now_us = hal_now;
    hal->serial_read = hal_read;
    hal->serial_write = hal_write;
    hal->pwm_write = hal_pwm;
    hal->led_show = hal_led;
}

void host_run(host_port *p, void *dev, void (*step)(void *dev),
              void (*row)(void *dev, const host_port *p, FILE *trace, double t_s),
              FILE *trace, double trace_ms, double duration_s)
{
    const uint64_t t0 = host_now_us(), period = (uint64_t)(trace_ms * 1000.0);
    uint64_t next_trace = t0;
    for (;;) {
        uint64_t now = host_now_us();
        if (host_stopping() || (duration_s > 0 && (double)(now - t0) >= duration_s * 1e6))
            break;
        host_wait(p, 1);
        step(dev);
        now = host_now_us();
        if (trace && now >= next_trace) {
            row(dev, p, trace, (double)(now - t0) * 1e-6);
            next_trace += period;
            if (next_trace < now)
                next_trace = now + period;
        }
    }
    if (trace)
        row(dev, p, trace, (double)(host_now_us() - t0) * 1e-6);
}

double host_num(const char *opt, const char *value, double lo, double hi)
{
    char *end;
    double v;
    if (value == NULL) {
        fprintf(stderr, "%s needs a value\n", opt);
        exit(2);
    }
    v = strtod(value, &end);
    if (end == value || *end != '\0' || !(v >= lo && v <= hi)) {
        fprintf(stderr, "%s %s: expected a number in [%g, %g]\n", opt, value, lo, hi);
        exit(2);
    }
    return v;
}
