/*
 * servo_board: the simulated servo controller on a pseudo-terminal.
 *
 *   servo_board [--servos N] [--min-us A] [--max-us B] [--rest-us C]
 *               [--speed US_PER_S] [--accel US_PER_S2]
 *               [--failsafe-ms MS] [--failsafe-speed US_PER_S]
 *               [--proto native|maestro|auto] [--name NAME]
 *               [--trace FILE] [--trace-ms MS] [--duration S]
 *
 * Prints "pty /dev/pts/N" as its first line, then serves until SIGTERM,
 * SIGINT or the duration, and prints a summary line. The trace CSV has a
 * row every trace-ms: time_s, state, proto, good, bad, lost, failsafes, then
 * per servo target_us, pos_us and pulse_us (what the PWM output sent).
 */
#include <stdlib.h>
#include <string.h>

#include "host.h"
#include "servo_board.h"

static const char *const state_name[] = {"waiting", "running", "failsafe"};
static const char *const rx_name[] = {"native", "maestro", "auto"};

static void usage(void)
{
    fprintf(stderr, "usage: servo_board [--servos N] [--min-us A] [--max-us B] [--rest-us C]\n"
                    "  [--speed US_PER_S] [--accel US_PER_S2] [--failsafe-ms MS]\n"
                    "  [--failsafe-speed US_PER_S] [--proto native|maestro|auto] [--name NAME]\n"
                    "  [--trace FILE] [--trace-ms MS] [--duration S]\n");
    exit(2);
}

static void step(void *dev)
{
    servo_board_step(dev);
}

/* p: the pulses as the outputs saw them */
static void trace_row(void *dev, const host_port *p, FILE *f, double t)
{
    const servo_board *sb = dev;
    fprintf(f, "%.4f,%s,%s,%lu,%lu,%lu,%lu", t, state_name[sb->link.state], rx_name[sb->rx],
            (unsigned long)sb->link.good, (unsigned long)sb->link.bad, (unsigned long)sb->link.lost,
            (unsigned long)sb->link.failsafes);
    for (unsigned i = 0; i < sb->cfg.n_servos; i++)
        fprintf(f, ",%.1f,%.1f,%u", sb->servo[i].target, sb->servo[i].pos, (unsigned)p->pulse[i]);
    fputc('\n', f);
}

int main(int argc, char **argv)
{
    static servo_board sb;
    static host_port port;
    sb_config cfg;
    fw_hal hal;
    const char *trace_path = NULL;
    FILE *trace = NULL;
    double trace_ms = 10, duration = 0;
    double min_us = 1000, max_us = 2000, rest_us = -1, speed = 5000, accel = 50000;
    unsigned n = 3;

    sb_config_default(&cfg, n);
    for (int i = 1; i < argc; i++) {
        const char *o = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(o, "--servos") == 0) n = (unsigned)host_num(o, v, 1, SB_MAX_SERVOS);
        else if (strcmp(o, "--min-us") == 0) min_us = host_num(o, v, 1, 4095);
        else if (strcmp(o, "--max-us") == 0) max_us = host_num(o, v, 1, 4095);
        else if (strcmp(o, "--rest-us") == 0) rest_us = host_num(o, v, 1, 4095);
        else if (strcmp(o, "--speed") == 0) speed = host_num(o, v, 0, 1e7);
        else if (strcmp(o, "--accel") == 0) accel = host_num(o, v, 0, 1e9);
        else if (strcmp(o, "--failsafe-ms") == 0) cfg.failsafe_ms = (uint32_t)host_num(o, v, 1, 600000);
        else if (strcmp(o, "--failsafe-speed") == 0) cfg.failsafe_speed = (float)host_num(o, v, 1, 1e7);
        else if (strcmp(o, "--trace-ms") == 0) trace_ms = host_num(o, v, 1, 10000);
        else if (strcmp(o, "--duration") == 0) duration = host_num(o, v, 0, 1e6);
        else if (strcmp(o, "--trace") == 0 && v) trace_path = v;
        else if (strcmp(o, "--name") == 0 && v) cfg.name = v;
        else if (strcmp(o, "--proto") == 0 && v) {
            if (strcmp(v, "native") == 0) cfg.rx_mode = SB_RX_NATIVE;
            else if (strcmp(v, "maestro") == 0) cfg.rx_mode = SB_RX_MAESTRO;
            else if (strcmp(v, "auto") == 0) cfg.rx_mode = SB_RX_AUTO;
            else { fprintf(stderr, "--proto %s: expected native, maestro or auto\n", v); return 2; }
        } else usage();
        i++;
    }
    if (rest_us < 0)
        rest_us = min_us;
    if (!(min_us <= rest_us && rest_us <= max_us)) {
        fprintf(stderr, "servo_board: need min-us <= rest-us <= max-us\n");
        return 2;
    }
    cfg.n_servos = n;
    for (unsigned i = 0; i < n; i++) {
        cfg.servo[i].min_us = (uint16_t)min_us;
        cfg.servo[i].max_us = (uint16_t)max_us;
        cfg.servo[i].rest_us = (uint16_t)rest_us;
        cfg.servo[i].max_speed = (float)speed;
        cfg.servo[i].max_accel = (float)accel;
    }
    if (trace_path && (trace = fopen(trace_path, "w")) == NULL) {
        perror(trace_path);
        return 1;
    }
    if (host_pty_open(&port) != 0) {
        perror("servo_board: pty");
        return 1;
    }
    host_signals();
    host_hal(&port, &hal);
    uint64_t t0 = host_now_us();
    if (servo_board_init(&sb, &cfg, &hal, t0) != 0) {
        fprintf(stderr, "servo_board: impossible configuration\n");
        return 2;
    }
    printf("pty %s\n", port.path);
    fflush(stdout);
    if (trace) {
        fprintf(trace, "time_s,state,proto,good,bad,lost,failsafes");
        for (unsigned i = 0; i < n; i++)
            fprintf(trace, ",s%u_target_us,s%u_pos_us,s%u_pulse_us", i, i, i);
        fputc('\n', trace);
    }
    host_run(&port, &sb, step, trace_row, trace, trace_ms, duration);
    if (trace)
        fclose(trace);
    printf("servo_board: good %lu bad %lu lost %lu failsafes %lu frames %lu\n",
           (unsigned long)sb.link.good, (unsigned long)sb.link.bad, (unsigned long)sb.link.lost,
           (unsigned long)sb.link.failsafes, (unsigned long)sb.frames);
    host_pty_close(&port);
    return 0;
}
