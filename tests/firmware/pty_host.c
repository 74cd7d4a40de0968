/*
 * The host side of the end-to-end firmware tests: opens the pseudo-terminal
 * a simulated controller printed, speaks to it through libavanim (maps,
 * encoders, the decoder) with real timing, and checks its answers. The
 * trace the firmware writes is checked afterwards by e2e_pty.sh.
 *
 *   pty_host servo PTY   native session with a servo_board
 *   pty_host hobby PTY   Maestro compact and Mini SSC with a servo_board (auto)
 *   pty_host led PTY     native session with a led_mask
 *
 * Prints "pty_host <session>: N passed, M failed"; exit status 1 on failure.
 */
#define _XOPEN_SOURCE 600
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <stdio.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "avanim.h"
#include "host.h"

static int pass_, fail_;

#define CHECK(c)                                                             \
    do {                                                                     \
        if (c) {                                                             \
            pass_++;                                                         \
        } else {                                                             \
            fail_++;                                                         \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #c); \
        }                                                                    \
    } while (0)

static int fd = -1;
static avanim_proto_decoder dec;
static int n_errors, n_nacks;

static void sleep_ms(long ms)
{
    struct timespec ts = {ms / 1000, (ms % 1000) * 1000000L};
    while (nanosleep(&ts, &ts) != 0 && errno == EINTR) {
    }
}

/* what a serial library does: raw 8N1, reads that return at once */
static int open_port(const char *path)
{
    fd = open(path, O_RDWR | O_NOCTTY);
    if (fd < 0)
        return -1;
    return host_tty_raw(fd, 0);
}

static void put(const uint8_t *p, size_t n)
{
    while (n > 0) {
        ssize_t w = write(fd, p, n);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0) {
            fail_++;
            fprintf(stderr, "write failed\n");
            return;
        }
        p += w;
        n -= (size_t)w;
    }
}

static void send_msg(const avanim_proto_msg *m)
{
    uint8_t w[AVANIM_PROTO_MAX_WIRE];
    size_t n;
    CHECK(avanim_proto_encode(m, w, sizeof w, &n) == AVANIM_OK);
    put(w, n);
}

/* Read for up to timeout_ms; returns 1 with *m as soon as a message of type
 * `want` arrives. ERROR and NACK messages on the way are counted. */
static int wait_msg(uint8_t want, int timeout_ms, avanim_proto_msg *m)
{
    for (int waited = 0; waited <= timeout_ms; waited += 5) {
        uint8_t b[256];
        struct pollfd p = {fd, POLLIN, 0};
        if (poll(&p, 1, 5) <= 0)
            continue;
        ssize_t n = read(fd, b, sizeof b);
        for (ssize_t i = 0; i < n; i++) {
            if (avanim_proto_decoder_push(&dec, b[i], m) != 1)
                continue;
            if (m->type == AVANIM_PROTO_MSG_ERROR)
                n_errors++;
            if (m->type == AVANIM_PROTO_MSG_NACK)
                n_nacks++;
            if (m->type == want) {
                /* the rest of this read belongs to later messages */
                for (ssize_t j = i + 1; j < n; j++) {
                    avanim_proto_msg later;
                    if (avanim_proto_decoder_push(&dec, b[j], &later) == 1) {
                        n_errors += later.type == AVANIM_PROTO_MSG_ERROR;
                        n_nacks += later.type == AVANIM_PROTO_MSG_NACK;
                    }
                }
                return 1;
            }
        }
    }
    return 0;
}

static void drain(void)
{
    avanim_proto_msg m;
    (void)wait_msg(0xff, 0, &m);
}

static void hello(const char *want_name, int want_channels, avanim_proto_hello *got)
{
    avanim_proto_msg m;
    static const uint8_t flush[] = {0x00}; /* ends whatever the port held */
    put(flush, 1);
    memset(&m, 0, sizeof m);
    m.type = AVANIM_PROTO_MSG_HELLO;
    m.u.hello.version = AVANIM_PROTO_VERSION;
    m.u.hello.max_rate_hz = 100;
    m.u.hello.name_len = 8;
    memcpy(m.u.hello.name, "pty_host", 8);
    send_msg(&m);
    CHECK(wait_msg(AVANIM_PROTO_MSG_HELLO, 2000, &m));
    CHECK(m.u.hello.version == AVANIM_PROTO_VERSION);
    CHECK(strcmp(m.u.hello.name, want_name) == 0);
    CHECK(m.u.hello.n_channels == want_channels);
    *got = m.u.hello;
}

static int heartbeat(avanim_proto_heartbeat *hb)
{
    avanim_proto_msg m;
    memset(&m, 0, sizeof m);
    m.type = AVANIM_PROTO_MSG_HEARTBEAT;
    m.u.heartbeat.state = AVANIM_PROTO_STATE_RUNNING;
    send_msg(&m);
    if (!wait_msg(AVANIM_PROTO_MSG_HEARTBEAT, 2000, &m))
        return 0;
    *hb = m.u.heartbeat;
    return 1;
}

static avanim_frame face(uint64_t t_us, float open, float width, float jaw)
{
    avanim_frame f;
    memset(&f, 0, sizeof f);
    f.time_us = t_us;
    f.controls[AVANIM_CONTROL_MOUTH_OPEN] = open;
    f.controls[AVANIM_CONTROL_MOUTH_WIDTH] = width;
    f.controls[AVANIM_CONTROL_JAW_OPEN] = jaw;
    return f;
}

/* ------------------------------------------------------- servo session */

static void servo_session(void)
{
    avanim_proto_hello h;
    avanim_proto_heartbeat hb;
    avanim_proto_msg m;
    avanim_map map;
    uint8_t w[AVANIM_PROTO_MAX_WIRE];
    size_t n;
    int bad_sent = 0;

    hello("servo_board", 3, &h);

    /* the map: jaw -> servo 0, opening -> servo 1, width -> servo 2 inverted */
    CHECK(avanim_map_init(&map, AVANIM_PROTO_NATIVE) == AVANIM_OK);
    map.n_outputs = h.n_channels;
    CHECK(avanim_map_add(&map, AVANIM_MAP_SOURCE_CONTROL(AVANIM_CONTROL_JAW_OPEN), 0, 1000, 2000) == 0);
    CHECK(avanim_map_add(&map, AVANIM_MAP_SOURCE_CONTROL(AVANIM_CONTROL_MOUTH_OPEN), 1, 1100, 1900) == 0);
    CHECK(avanim_map_add(&map, AVANIM_MAP_SOURCE_CONTROL(AVANIM_CONTROL_MOUTH_WIDTH), 2, 1000, 2000) == 0);
    map.entry[2].invert = 1;
    CHECK(avanim_map_encode_config(&map, 400, w, sizeof w, &n) == AVANIM_OK);
    put(w, n);
    CHECK(wait_msg(AVANIM_PROTO_MSG_ACK, 2000, &m) && m.u.ack.type == AVANIM_PROTO_MSG_CONFIG);

    /* a CONFIG naming servo 7 of a 3-servo board: NACK, old map kept */
    memset(&m, 0, sizeof m);
    m.type = AVANIM_PROTO_MSG_CONFIG;
    m.u.config.n_channels = 1;
    m.u.config.channel[0] = (avanim_proto_channel){7, 0, 1000, 2000, 1000};
    send_msg(&m);
    CHECK(wait_msg(AVANIM_PROTO_MSG_NACK, 2000, &m) && m.u.ack.error == AVANIM_ERR_PROTO_OUTPUT);
    bad_sent++;

    /* 100 frames at 100 per second: the jaw opens 0 -> 0.8 (1000 -> 1800 us).
     * Before every tenth a corrupt frame asking for 1999 us; once, garbage. */
    for (int k = 0; k < 100; k++) {
        avanim_frame f = face((uint64_t)k * 10000u, 0.5f, 0.5f, 0.8f * (float)k / 99.0f);
        if (k % 10 == 5) {
            avanim_frame evil = face(0, 0.5f, 0.5f, 0.999f);
            CHECK(avanim_map_encode(&map, &evil, (uint16_t)k, w, sizeof w, &n) == AVANIM_OK);
            w[n - 2] ^= 0x40; /* a CRC bit */
            if (w[n - 2] == 0)
                w[n - 2] = 0x40;
            put(w, n);
            bad_sent++;
        }
        if (k == 50) {
            static const uint8_t garbage[] = {0x11, 0x22, 0x33, 0x00};
            put(garbage, sizeof garbage);
            bad_sent++;
        }
        CHECK(avanim_map_encode(&map, &f, (uint16_t)k, w, sizeof w, &n) == AVANIM_OK);
        put(w, n);
        sleep_ms(10);
        drain();
    }
    CHECK(heartbeat(&hb));
    CHECK(hb.state == AVANIM_PROTO_STATE_RUNNING);
    CHECK(hb.rx_bad == (uint32_t)bad_sent);       /* 1 config + 10 frames + garbage */
    CHECK(hb.rx_good == 1u + 1u + 100u + 1u);      /* hello, config, frames, heartbeat */
    CHECK(n_errors == bad_sent - 1);               /* one ERROR per corrupt frame */
    CHECK(n_nacks == 1);
    fprintf(stderr, "servo: device counted good %u bad %u\n", (unsigned)hb.rx_good, (unsigned)hb.rx_bad);

    /* silence: failsafe after 400 ms, easing the jaw shut (800 us at 2000 us/s) */
    sleep_ms(1500);
    CHECK(heartbeat(&hb));
    CHECK(hb.state == AVANIM_PROTO_STATE_FAILSAFE);

    /* the next good frame brings it back */
    {
        avanim_frame f = face(2000000, 0.2f, 0.5f, 0.5f);
        CHECK(avanim_map_encode(&map, &f, 500, w, sizeof w, &n) == AVANIM_OK);
        put(w, n);
        sleep_ms(20);
        CHECK(heartbeat(&hb));
        CHECK(hb.state == AVANIM_PROTO_STATE_RUNNING);
    }
}

/* ------------------------------------------------------- hobby session */

static int read_exact(uint8_t *p, size_t n, int timeout_ms)
{
    size_t got = 0;
    for (int waited = 0; got < n && waited <= timeout_ms; waited += 5) {
        struct pollfd pf = {fd, POLLIN, 0};
        if (poll(&pf, 1, 5) <= 0)
            continue;
        ssize_t r = read(fd, p + got, n - got);
        if (r > 0)
            got += (size_t)r;
    }
    return got == n;
}

static void hobby_session(void)
{
    avanim_map map;
    uint8_t w[64], pos[2];
    size_t n;

    /* Maestro Set Target through the map: jaw 0.5 -> 1500 us on channel 0,
     * three times (the board detects the protocol on the third) */
    CHECK(avanim_map_init(&map, AVANIM_PROTO_MAESTRO) == AVANIM_OK);
    map.n_outputs = 4;
    CHECK(avanim_map_add(&map, AVANIM_MAP_SOURCE_CONTROL(AVANIM_CONTROL_JAW_OPEN), 0, 1000, 2000) == 0);
    for (int k = 0; k < 3; k++) {
        avanim_frame f = face(0, 0, 0, 0.5f);
        CHECK(avanim_map_encode(&map, &f, 0, w, sizeof w, &n) == AVANIM_OK);
        put(w, n);
        sleep_ms(10);
    }
    /* Set Multiple Targets: channels 1, 2 to 1250 us and 1750 us */
    {
        uint16_t t[2] = {5000, 7000};
        CHECK(avanim_proto_maestro_multi(1, t, 2, w, sizeof w, &n) == AVANIM_OK);
        put(w, n);
    }
    /* Mini SSC: channel 3 to 254 = the top of its range, 2000 us */
    CHECK(avanim_proto_ssc(3, 254, w, sizeof w, &n) == AVANIM_OK);
    put(w, n);
    sleep_ms(400); /* let them arrive */

    /* Get Position: 1500 us = 6000 = 0x1770, low byte first */
    {
        static const uint8_t gp0[] = {0x90, 0x00}, gp1[] = {0x90, 0x01};
        put(gp0, 2);
        CHECK(read_exact(pos, 2, 1000) && pos[0] == 0x70 && pos[1] == 0x17);
        put(gp1, 2);
        CHECK(read_exact(pos, 2, 1000) && pos[0] == 0x88 && pos[1] == 0x13); /* 5000 */
    }
    /* a malformed command: a command byte in the middle of Set Target */
    {
        static const uint8_t broken[] = {0x84, 0x00, 0x84, 0x01, 0x70, 0x2e};
        put(broken, sizeof broken); /* channel 1 -> 1500 us after the abort */
    }
    sleep_ms(200);
}

/* --------------------------------------------------------- led session */

static void led_session(void)
{
    avanim_proto_hello h;
    avanim_proto_heartbeat hb;
    avanim_proto_msg m;
    avanim_map map;
    uint8_t w[AVANIM_PROTO_MAX_WIRE];
    size_t n;

    hello("led_mask", 3, &h);
    CHECK(avanim_map_init(&map, AVANIM_PROTO_NATIVE) == AVANIM_OK);
    CHECK(avanim_map_add(&map, AVANIM_MAP_SOURCE_CONTROL(AVANIM_CONTROL_MOUTH_OPEN), 0, 0, 255) == 0);
    CHECK(avanim_map_add(&map, AVANIM_MAP_SOURCE_CONTROL(AVANIM_CONTROL_MOUTH_WIDTH), 1, 0, 255) == 0);
    CHECK(avanim_map_encode_config(&map, 200, w, sizeof w, &n) == AVANIM_OK);
    put(w, n);
    CHECK(wait_msg(AVANIM_PROTO_MSG_ACK, 2000, &m));
    /* open and close the mouth twice, 60 frames */
    for (int k = 0; k < 60; k++) {
        float open = 0.5f - 0.5f * cosf(2.0f * 3.14159265f * (float)k / 30.0f);
        avanim_frame f = face((uint64_t)k * 10000u, open, 0.3f + 0.7f * open, 0);
        CHECK(avanim_map_encode(&map, &f, (uint16_t)k, w, sizeof w, &n) == AVANIM_OK);
        if (k == 20)
            w[4] ^= 0x01; /* one damaged frame */
        put(w, n);
        sleep_ms(10);
        drain();
    }
    CHECK(heartbeat(&hb));
    CHECK(hb.rx_bad == 1);
    CHECK(hb.state == AVANIM_PROTO_STATE_RUNNING);
    sleep_ms(600);
    CHECK(heartbeat(&hb));
    CHECK(hb.state == AVANIM_PROTO_STATE_FAILSAFE);
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: pty_host servo|hobby|led PTY\n");
        return 2;
    }
    if (open_port(argv[2]) != 0) {
        perror(argv[2]);
        return 1;
    }
    avanim_proto_decoder_init(&dec);
    if (strcmp(argv[1], "servo") == 0)
        servo_session();
    else if (strcmp(argv[1], "hobby") == 0)
        hobby_session();
    else if (strcmp(argv[1], "led") == 0)
        led_session();
    else
        return 2;
    close(fd);
    printf("pty_host %s: %d passed, %d failed\n", argv[1], pass_, fail_);
    return fail_ ? 1 : 0;
}
