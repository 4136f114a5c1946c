/* Replay harness of the exported cascade: feeds the recorded states and references of
 * check/flight.txt to the library and compares its commands with the Python controller's.
 * Prints one JSON line. Usage: ./harness check/flight.txt [text_bytes data_bytes bss_bytes]
 * (the sizes of the library's object files, from `size`, for the report).
 *
 * Timing: one warm-up replay, then PASSES timed replays. A step's time is its fastest over the
 * timed replays (what the computation costs on these data, without the preemptions and cache
 * evictions of a shared, non-real-time machine); *_max is the slowest step so measured and
 * *_max_raw the slowest single call observed. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "tiltrotor.h"

#define PASSES 7

static tiltrotor_ctx ctx; /* the library's whole state: static, no heap */

static double now_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return 1e6 * (double)ts.tv_sec + 1e-3 * (double)ts.tv_nsec;
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *v, int n) {
    if (n == 0) return 0.0;
    qsort(v, (size_t)n, sizeof *v, by_value);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

static double max_of(const double *v, int n) {
    double m = 0.0;
    for (int i = 0; i < n; ++i) m = v[i] > m ? v[i] : m;
    return m;
}

int main(int argc, char **argv) {
    char magic[32];
    int version, n, ratio;
    if (argc < 2) {
        fprintf(stderr, "usage: %s flight.txt [text data bss]\n", argv[0]);
        return 2;
    }
    FILE *f = fopen(argv[1], "r");
    if (!f || fscanf(f, "%31s %d %d %d", magic, &version, &n, &ratio) != 4 ||
        strcmp(magic, "tiltrotor-flight") != 0 || version != 1 || n < 1 || ratio != TR_RATIO) {
        fprintf(stderr, "%s: not a tiltrotor-flight 1 file for this library\n", argv[1]);
        return 2;
    }
    /* per step: x (20), ref (20), the Python commands u (4) and, on outer steps, phi_d, theta_d */
    const int row = 46;
    double *data = malloc(sizeof(double) * (size_t)n * row);
    double *t_in = malloc(sizeof(double) * (size_t)n);
    double *t_out = malloc(sizeof(double) * (size_t)(n / ratio + 1));
    if (!data || !t_in || !t_out) return 3;
    for (long i = 0; i < (long)n * row; ++i)
        if (fscanf(f, "%lf", &data[i]) != 1) {
            fprintf(stderr, "%s: truncated at value %ld\n", argv[1], i);
            return 2;
        }
    fclose(f);
    double max_diff = 0.0;
    int faults = 0, n_out = 0, events = 0, active = 0;
    double raw_in = 0.0, raw_out = 0.0;
    for (int k = 0; k < n; ++k) t_in[k] = INFINITY;
    for (int j = 0; j <= n / ratio; ++j) t_out[j] = INFINITY;
    for (int pass = 0; pass <= PASSES; ++pass) { /* pass 0 warms the caches */
        tiltrotor_init(&ctx);
        n_out = 0;
        for (int k = 0; k < n; ++k) {
            const double *x_meas = data + (long)k * row, *ref = x_meas + 20;
            const double *u_py = x_meas + 40, *cmd_py = x_meas + 44;
            double u[4], x[20];
            tiltrotor_outer_out out;
            if (tiltrotor_predict(&ctx, x_meas, x) < 0) {
                faults += pass == 0;
                continue;
            }
            if (k % ratio == 0) {
                double t0 = now_us();
                int ev = tiltrotor_outer_step(&ctx, x, ref, &out);
                double dt = now_us() - t0;
                if (pass > 0) {
                    t_out[n_out] = dt < t_out[n_out] ? dt : t_out[n_out];
                    raw_out = dt > raw_out ? dt : raw_out;
                }
                ++n_out;
                if (ev < 0) {
                    faults += pass == 0;
                } else {
                    events |= ev;
                    active += pass == 1 && out.n_active > 0;
                    for (int i = 0; i < 2; ++i) {
                        double d = fabs(out.attitude[i] - cmd_py[i]);
                        max_diff = d > max_diff || isnan(d) ? d : max_diff;
                    }
                }
            }
            double t0 = now_us();
            int ev = tiltrotor_inner_step(&ctx, x, ref, u, NULL);
            double dt = now_us() - t0;
            if (pass > 0) {
                t_in[k] = dt < t_in[k] ? dt : t_in[k];
                raw_in = dt > raw_in ? dt : raw_in;
            }
            if (ev < 0) {
                faults += pass == 0;
                continue;
            }
            for (int i = 0; i < 4; ++i) {
                double d = fabs(u[i] - u_py[i]);
                max_diff = d > max_diff || isnan(d) ? d : max_diff;
            }
        }
    }
    long text = argc > 2 ? atol(argv[2]) : -1, dat = argc > 3 ? atol(argv[3]) : 0;
    long bss = argc > 4 ? atol(argv[4]) : 0;
    double in_max = max_of(t_in, n), out_max = max_of(t_out, n_out);
    double in_med = median(t_in, n), out_med = median(t_out, n_out);
    printf("{\"max_abs_difference\": %.3e, \"inner_step_us_median\": %.3f, "
           "\"inner_step_us_max\": %.3f, \"outer_step_us_median\": %.3f, "
           "\"outer_step_us_max\": %.3f, \"inner_step_us_max_raw\": %.3f, "
           "\"outer_step_us_max_raw\": %.3f, \"text_bytes\": %ld, \"static_ram_bytes\": %ld, "
           "\"context_bytes\": %lu, \"steps\": %d, \"outer_steps\": %d, \"faults\": %d, "
           "\"events\": %d, \"active_steps\": %d}\n",
           max_diff, in_med, in_max, out_med, out_max, raw_in, raw_out, text,
           dat + bss + (long)tiltrotor_ctx_size(), tiltrotor_ctx_size(), n, n_out, faults,
           events, active);
    free(data);
    free(t_in);
    free(t_out);
    return faults ? 1 : 0;
}
