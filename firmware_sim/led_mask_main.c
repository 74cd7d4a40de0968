/*
 * led_mask: the simulated LED mask on a pseudo-terminal.
 *
 *   led_mask [--width W] [--height H] [--color RRGGBB] [--failsafe-ms MS]
 *            [--ppm-dir DIR] [--ppm-scale N] [--name NAME]
 *            [--trace FILE] [--trace-ms MS] [--duration S]
 *
 * Prints "pty /dev/pts/N" as its first line, then serves until SIGTERM,
 * SIGINT or the duration. Every image the LEDs show is written as
 * DIR/frame_NNNNNN.ppm (binary PPM, each LED an N x N block). The trace CSV
 * has: time_s, state, good, bad, lost, failsafes, open_level, width_level,
 * lit_leds, images.
 */
#include <stdlib.h>
#include <string.h>

#include "host.h"
#include "led_mask.h"

static const char *const state_name[] = {"waiting", "running", "failsafe"};

typedef struct {
    const char *dir;
    unsigned scale;
    unsigned long written;
    int failed;
} ppm_out;

static void write_ppm(void *user, const uint8_t *rgb, uint16_t w, uint16_t h)
{
    ppm_out *o = user;
    char path[1024];
    FILE *f;
    if (!o->dir || o->failed)
        return;
    snprintf(path, sizeof path, "%s/frame_%06lu.ppm", o->dir, o->written);
    f = fopen(path, "wb");
    if (!f) {
        perror(path);
        o->failed = 1;
        return;
    }
    fprintf(f, "P6\n%u %u\n255\n", (unsigned)w * o->scale, (unsigned)h * o->scale);
    for (unsigned r = 0; r < (unsigned)h * o->scale; r++)
        for (unsigned c = 0; c < (unsigned)w * o->scale; c++)
            fwrite(rgb + 3 * ((r / o->scale) * w + c / o->scale), 1, 3, f);
    if (fclose(f) != 0)
        o->failed = 1;
    o->written++;
}

static void usage(void)
{
    fprintf(stderr, "usage: led_mask [--width W] [--height H] [--color RRGGBB] [--failsafe-ms MS]\n"
                    "  [--ppm-dir DIR] [--ppm-scale N] [--name NAME] [--trace FILE] [--trace-ms MS]\n"
                    "  [--duration S]\n");
    exit(2);
}

static void step(void *dev)
{
    led_mask_step(dev);
}

static void trace_row(void *dev, const host_port *p, FILE *f, double t)
{
    const led_mask *lm = dev;
    (void)p;
    fprintf(f, "%.4f,%s,%lu,%lu,%lu,%lu,%d,%d,%lu,%lu\n", t, state_name[lm->link.state],
            (unsigned long)lm->link.good, (unsigned long)lm->link.bad, (unsigned long)lm->link.lost,
            (unsigned long)lm->link.failsafes, lm->shown_open, lm->shown_width,
            (unsigned long)lm->lit, (unsigned long)lm->images);
}

int main(int argc, char **argv)
{
    static led_mask lm;
    static host_port port;
    lm_config cfg;
    fw_hal hal;
    ppm_out ppm = {NULL, 8, 0, 0};
    const char *trace_path = NULL;
    FILE *trace = NULL;
    double trace_ms = 10, duration = 0;

    lm_config_default(&cfg);
    for (int i = 1; i < argc; i++) {
        const char *o = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(o, "--width") == 0) cfg.width = (uint16_t)host_num(o, v, 4, LM_MAX_W);
        else if (strcmp(o, "--height") == 0) cfg.height = (uint16_t)host_num(o, v, 3, LM_MAX_H);
        else if (strcmp(o, "--failsafe-ms") == 0) cfg.failsafe_ms = (uint32_t)host_num(o, v, 1, 600000);
        else if (strcmp(o, "--ppm-scale") == 0) ppm.scale = (unsigned)host_num(o, v, 1, 64);
        else if (strcmp(o, "--trace-ms") == 0) trace_ms = host_num(o, v, 1, 10000);
        else if (strcmp(o, "--duration") == 0) duration = host_num(o, v, 0, 1e6);
        else if (strcmp(o, "--ppm-dir") == 0 && v) ppm.dir = v;
        else if (strcmp(o, "--trace") == 0 && v) trace_path = v;
        else if (strcmp(o, "--name") == 0 && v) cfg.name = v;
        else if (strcmp(o, "--color") == 0 && v) {
            char *end;
            unsigned long c = strtoul(v, &end, 16);
            if (strlen(v) != 6 || *end != '\0') {
                fprintf(stderr, "--color %s: expected RRGGBB\n", v);
                return 2;
            }
            cfg.rgb[0] = (uint8_t)(c >> 16);
            cfg.rgb[1] = (uint8_t)((c >> 8) & 0xffu);
            cfg.rgb[2] = (uint8_t)(c & 0xffu);
        } else usage();
        i++;
    }
    if (trace_path && (trace = fopen(trace_path, "w")) == NULL) {
        perror(trace_path);
        return 1;
    }
    if (host_pty_open(&port) != 0) {
        perror("led_mask: pty");
        return 1;
    }
    host_signals();
    host_hal(&port, &hal);
    port.on_led = write_ppm;
    port.user = &ppm;
    uint64_t t0 = host_now_us();
    if (led_mask_init(&lm, &cfg, &hal, t0) != 0) {
        fprintf(stderr, "led_mask: impossible configuration\n");
        return 2;
    }
    printf("pty %s\n", port.path);
    fflush(stdout);
    if (trace)
        fprintf(trace, "time_s,state,good,bad,lost,failsafes,open_level,width_level,lit_leds,images\n");
    host_run(&port, &lm, step, trace_row, trace, trace_ms, duration);
    if (trace)
        fclose(trace);
    printf("led_mask: good %lu bad %lu lost %lu failsafes %lu images %lu ppm %lu\n",
           (unsigned long)lm.link.good, (unsigned long)lm.link.bad, (unsigned long)lm.link.lost,
           (unsigned long)lm.link.failsafes, (unsigned long)lm.images, ppm.written);
    host_pty_close(&port);
    return ppm.failed ? 1 : 0;
}
