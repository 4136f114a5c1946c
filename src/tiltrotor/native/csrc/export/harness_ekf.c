/* Replay harness of the exported flight computer (tiltrotor_fc.h): feeds the sensor readings
 * and applied inputs of check/flight.txt, recorded from a flight of the compiled closed loop,
 * to the filter and the cascade, and compares the estimate of every step and the command
 * (and, on outer steps, the attitude command) with the recorded ones, each difference scaled
 * by max(1, |recorded|). Prints one JSON line; exits 1 when a difference exceeds TOLERANCE or
 * a call faulted. Usage: ./harness check/flight.txt [text_bytes data_bytes bss_bytes].
 *
 * Timing: one warm-up replay, then PASSES timed ones; a step's time (its readings given, the
 * filter and the cascade stepped) is its fastest over the timed replays. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "tiltrotor_fc.h"

#define PASSES 3
#define TOLERANCE 1e-9
/* per step: its reading count, ref (20), u_applied (4), estimate (20), u (4), attitude (2) */
#define ROW 51
#define READING 8 /* kind, time, value (6) */

static tiltrotor_fc fc; /* the flight computer's whole state: static, no heap */

static double now_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return 1e6 * (double)ts.tv_sec + 1e-3 * (double)ts.tv_nsec;
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* The largest |a - b| / max(1, |b|) of n entries, with the one so far (NaN wins). */
static double worse(double so_far, const double *a, const double *b, int n) {
    for (int i = 0; i < n; ++i) {
        double d = fabs(a[i] - b[i]) / fmax(1.0, fabs(b[i]));
        so_far = d > so_far || isnan(d) ? d : so_far;
    }
    return so_far;
}

static int read_values(FILE *f, double *v, long n, const char *path) {
    for (long i = 0; i < n; ++i)
        if (fscanf(f, "%lf", &v[i]) != 1) {
            fprintf(stderr, "%s: truncated\n", path);
            return 1;
        }
    return 0;
}

int main(int argc, char **argv) {
    char magic[32];
    int version, n, ratio, total;
    double launch[4];
    if (argc < 2) {
        fprintf(stderr, "usage: %s flight.txt [text data bss]\n", argv[0]);
        return 2;
    }
    FILE *f = fopen(argv[1], "r");
    if (!f || fscanf(f, "%31s %d %d %d %d", magic, &version, &n, &ratio, &total) != 5 ||
        strcmp(magic, "tiltrotor-ekf-flight") != 0 || version != 1 || n < 1 ||
        ratio != TR_RATIO || total < 0) {
        fprintf(stderr, "%s: not a tiltrotor-ekf-flight 1 file for this library\n", argv[1]);
        return 2;
    }
    double *rows = malloc(sizeof(double) * (size_t)n * ROW);
    double *readings = malloc(sizeof(double) * (size_t)(total + 1) * READING);
    int *first = malloc(sizeof(int) * (size_t)(n + 1));
    double *t_step = malloc(sizeof(double) * (size_t)n);
    if (!rows || !readings || !first || !t_step) return 3;
    if (read_values(f, launch, 4, argv[1])) return 2;
    first[0] = 0;
    for (int k = 0; k < n; ++k) {
        if (read_values(f, rows + (long)k * ROW, ROW, argv[1])) return 2;
        int m = (int)rows[(long)k * ROW];
        if (m < 0 || first[k] + m > total) {
            fprintf(stderr, "%s: step %d: bad reading count\n", argv[1], k);
            return 2;
        }
        first[k + 1] = first[k] + m;
        if (read_values(f, readings + (long)first[k] * READING, (long)m * READING, argv[1]))
            return 2;
    }
    fclose(f);
    double est_diff = 0.0, cmd_diff = 0.0;
    int faults = 0, refused = 0, n_out = 0;
    for (int k = 0; k < n; ++k) t_step[k] = INFINITY;
    for (int pass = 0; pass <= PASSES; ++pass) { /* pass 0 warms the caches and compares */
        faults += tiltrotor_fc_init(&fc, launch) < 0;
        for (int k = 0; k < n; ++k) {
            const double *row = rows + (long)k * ROW, *ref = row + 1, *u_applied = row + 21;
            const double *est_rec = row + 25, *u_rec = row + 45, *att_rec = row + 49;
            double u[4], x_hat[20];
            double t0 = now_us();
            for (int r = first[k]; r < first[k + 1]; ++r) {
                const double *rd = readings + (long)r * READING;
                int refusal = tiltrotor_fc_reading(&fc, (int)rd[0], rd[1], rd + 2) < 0;
                refused += pass == 0 && refusal;
            }
            int rc = tiltrotor_fc_step(&fc, ref, u_applied, u, x_hat);
            double dt = now_us() - t0;
            if (pass > 0) t_step[k] = dt < t_step[k] ? dt : t_step[k];
            if (pass > 0) continue;
            if (rc < 0 || (k % ratio == 0 && fc.outer_events < 0)) {
                ++faults;
                continue;
            }
            est_diff = worse(est_diff, x_hat, est_rec, 20);
            cmd_diff = worse(cmd_diff, u, u_rec, 4);
            if (k % ratio == 0) {
                cmd_diff = worse(cmd_diff, fc.outer.attitude, att_rec, 2);
                ++n_out;
            }
        }
    }
    int accepted = 0, rejected = 0;
    for (int i = 0; i < TR_EKF_KINDS; ++i) {
        accepted += fc.ekf.accepted[i];
        rejected += fc.ekf.rejected[i];
    }
    qsort(t_step, (size_t)n, sizeof *t_step, by_value);
    long text = argc > 2 ? atol(argv[2]) : -1, dat = argc > 3 ? atol(argv[3]) : 0;
    long bss = argc > 4 ? atol(argv[4]) : 0;
    int ok = faults == 0 && refused == 0 && est_diff <= TOLERANCE && cmd_diff <= TOLERANCE;
    printf("{\"max_abs_difference\": %.3e, \"estimate_difference\": %.3e, \"pass\": %s, "
           "\"step_us_median\": %.3f, \"step_us_max\": %.3f, \"text_bytes\": %ld, "
           "\"static_ram_bytes\": %ld, \"context_bytes\": %lu, \"steps\": %d, "
           "\"outer_steps\": %d, \"readings\": %d, \"accepted\": %d, \"rejected\": %d, "
           "\"too_old\": %d, \"refused\": %d, \"faults\": %d}\n",
           cmd_diff, est_diff, ok ? "true" : "false", t_step[n / 2], t_step[n - 1], text,
           dat + bss + (long)tiltrotor_fc_size(), tiltrotor_fc_size(), n, n_out, total,
           accepted, rejected, fc.ekf.too_old, refused, faults);
    free(rows);
    free(readings);
    free(first);
    free(t_step);
    return ok ? 0 : 1;
}
