/* example_main.c: a periodic loop around the generated controller of scenario "@SCENARIO@"
 * (written by `ftoc codegen`).
 *
 *   ./ftoc_example [--periods N] [--no-rt]   every FTOC_TS s on absolute time
 *                                            (clock_nanosleep, CLOCK_MONOTONIC), against a
 *                                            stub plant: the controller's nominal robot,
 *                                            without friction or disturbance
 *   ./ftoc_example --stdin                   one line "t q_1 .. q_n [qd_1 .. qd_n]" in, one
 *                                            line "u_1 .. u_n status" out (no pacing)
 *
 * Each ftoc_step's latency is measured (CLOCK_MONOTONIC) and summarised (p50, p99, max), as
 * is the lateness of each wake-up.  SCHED_FIFO and mlockall are asked for, and the loop says
 * whether it got them: without them (no CAP_SYS_NICE / CAP_IPC_LOCK, an unprivileged
 * container) the figures are those of an ordinary process, not of a real-time one.
 *
 * Unlike ftoc_controller.c this file is POSIX, not only C99.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <math.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

#include "ftoc_controller.h"

/* the scenario's initial position (initial.q0) */
static const ftoc_real Q0[FTOC_N] = @Q0@;

#define HIST_BINS 20000 /* latency histogram: 50 ns bins up to 1 ms */
#define HIST_NS 50
#define PLANT_SUBSTEPS 10

static ftoc_state ctrl;          /* the controller: static storage */
static unsigned long hist[HIST_BINS];
static unsigned long late_hist[HIST_BINS];

static long long ns_between(const struct timespec *a, const struct timespec *b)
{
    return (long long)(b->tv_sec - a->tv_sec) * 1000000000LL + (b->tv_nsec - a->tv_nsec);
}

static void add(unsigned long *h, long long ns)
{
    long long bin = ns / HIST_NS;
    if (bin < 0) {
        bin = 0;
    }
    if (bin >= HIST_BINS) {
        bin = HIST_BINS - 1;
    }
    h[bin] += 1;
}

static double quantile_us(const unsigned long *h, unsigned long count, double p)
{
    unsigned long want = (unsigned long)ceil(p * (double)count);
    unsigned long seen = 0;
    int b;
    if (want < 1) {
        want = 1;
    }
    for (b = 0; b < HIST_BINS; ++b) {
        seen += h[b];
        if (seen >= want) {
            return (double)(b + 1) * HIST_NS / 1000.0;
        }
    }
    return (double)HIST_BINS * HIST_NS / 1000.0;
}

static void realtime_setup(void)
{
    struct sched_param sp;
    char stack[64 * 1024];
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = sched_get_priority_max(SCHED_FIFO) - 10;
    if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0) {
        printf("SCHED_FIFO: yes, priority %d\n", sp.sched_priority);
    } else {
        printf("SCHED_FIFO: not permitted (%s): ordinary scheduling, the latencies below are "
               "not those of a real-time process\n", strerror(errno));
    }
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) {
        printf("mlockall: yes, memory locked\n");
    } else {
        printf("mlockall: not permitted (%s): pages may fault in the loop\n", strerror(errno));
    }
    memset(stack, 0, sizeof stack); /* touch the stack the loop will use */
    if (stack[sizeof stack - 1] != 0) {
        printf("?\n");
    }
}

static int run_stdin(void)
{
    char line[8192];
    ftoc_real q[FTOC_N], qd[FTOC_N], u[FTOC_N];
    int started = 0;
    while (fgets(line, sizeof line, stdin) != NULL) {
        char *p = line;
        char *end;
        double t;
        int i, status;
        if (line[0] == '#' || line[0] == '\n') {
            continue;
        }
        t = strtod(p, &end);
        if (end == p) {
            fprintf(stderr, "ftoc_example: expected a time at the start of: %s", line);
            return 2;
        }
        p = end;
        for (i = 0; i < FTOC_N; ++i) {
            q[i] = (ftoc_real)strtod(p, &end);
            if (end == p) {
                fprintf(stderr, "ftoc_example: expected %d positions in: %s", FTOC_N, line);
                return 2;
            }
            p = end;
        }
        for (i = 0; i < FTOC_N; ++i) {
            qd[i] = (ftoc_real)strtod(p, &end);
            if (end == p) {
                if (FTOC_NEEDS_VELOCITY) {
                    fprintf(stderr, "ftoc_example: this law needs %d velocities after the "
                            "positions in: %s", FTOC_N, line);
                    return 2;
                }
                break;
            }
            p = end;
        }
        if (!started) {
            ftoc_reset(&ctrl, q);
            started = 1;
        }
        status = ftoc_step(&ctrl, (ftoc_real)t, q, FTOC_NEEDS_VELOCITY ? qd : NULL, u);
        for (i = 0; i < FTOC_N; ++i) {
            printf("%.17g ", (double)u[i]);
        }
        printf("%d\n", status);
    }
    return 0;
}

int main(int argc, char **argv)
{
    long periods = 1000;
    int use_rt = 1;
    int i, k;
    ftoc_real q[FTOC_N], qd[FTOC_N], qdd[FTOC_N], u[FTOC_N], xd[FTOC_N];
    ftoc_model_work plant; /* the stub plant's own model buffers */
    struct timespec next, t0, t1;
    const long period_ns = (long)llround(FTOC_TS * 1e9);
    unsigned long counts[8] = {0};
    long long worst = 0, worst_late = 0;
    unsigned long overruns = 0;
    double max_err = 0.0, last_err = 0.0;
    for (i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "--stdin") == 0) {
            return run_stdin();
        } else if (strcmp(argv[i], "--periods") == 0 && i + 1 < argc) {
            periods = strtol(argv[++i], NULL, 10);
        } else if (strcmp(argv[i], "--no-rt") == 0) {
            use_rt = 0;
        } else {
            fprintf(stderr, "usage: %s [--periods N] [--no-rt] | --stdin\n", argv[0]);
            return 2;
        }
    }
    if (periods < 1) {
        fprintf(stderr, "ftoc_example: --periods must be >= 1\n");
        return 2;
    }
    printf("ftoc controller \"%s\" (%s law, %d joints, Ts = %g s, delay %u, %s)\n",
           "@SCENARIO@", FTOC_LAW, FTOC_N, (double)FTOC_TS, (unsigned)FTOC_DELAY,
           FTOC_PRECISION);
    if (use_rt) {
        realtime_setup();
    }
    for (i = 0; i < FTOC_N; ++i) {
        q[i] = Q0[i];
        qd[i] = (ftoc_real)0;
    }
    ftoc_reset(&ctrl, q);
    clock_gettime(CLOCK_MONOTONIC, &next);
    for (k = 0; k < periods; ++k) {
        const ftoc_real t = (ftoc_real)k * FTOC_TS;
        const ftoc_real h = FTOC_TS / PLANT_SUBSTEPS;
        int status, s;
        next.tv_nsec += period_ns;
        while (next.tv_nsec >= 1000000000L) {
            next.tv_nsec -= 1000000000L;
            next.tv_sec += 1;
        }
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR) {
        }
        clock_gettime(CLOCK_MONOTONIC, &t0);
        status = ftoc_step(&ctrl, t, q, qd, u);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        add(hist, ns_between(&t0, &t1));
        add(late_hist, ns_between(&next, &t0));
        if (ns_between(&t0, &t1) > worst) {
            worst = ns_between(&t0, &t1);
        }
        if (ns_between(&next, &t0) > worst_late) {
            worst_late = ns_between(&next, &t0);
        }
        if (ns_between(&next, &t1) > period_ns) { /* the step ended after the next tick */
            overruns += 1;
        }
        counts[status >= 0 && status < 8 ? status : 7] += 1;
        if (status >= FTOC_ERR_INPUT) {
            printf("period %d: %s\n", k, ftoc_status_string(status));
            break;
        }
        /* the stub plant over the period: the nominal robot under u, semi-implicit Euler */
        for (s = 0; s < PLANT_SUBSTEPS; ++s) {
            if (ftoc_nominal_acceleration(&plant, q, qd, u, qdd) != FTOC_OK) {
                printf("the stub plant's mass matrix is singular\n");
                return 1;
            }
            for (i = 0; i < FTOC_N; ++i) {
                qd[i] += h * qdd[i];
                q[i] += h * qd[i];
            }
        }
        ftoc_reference(t + FTOC_TS, xd);
        last_err = 0.0;
        for (i = 0; i < FTOC_N; ++i) {
            const double e = fabs((double)(q[i] - xd[i]));
            if (e > last_err) {
                last_err = e;
            }
        }
        if (last_err > max_err) {
            max_err = last_err;
        }
    }
    {
        unsigned long done = 0;
        for (i = 0; i < 8; ++i) {
            done += counts[i];
        }
        printf("periods %lu: ok %lu, guarded %lu, failed %lu\n", done, counts[FTOC_OK],
               counts[FTOC_GUARDED], done - counts[FTOC_OK] - counts[FTOC_GUARDED]);
        printf("ftoc_step latency (us): p50 %.2f  p99 %.2f  max %.2f\n",
               quantile_us(hist, done, 0.5), quantile_us(hist, done, 0.99), worst / 1000.0);
        printf("wake-up lateness (us): p50 %.1f  p99 %.1f  max %.1f; overruns %lu\n",
               quantile_us(late_hist, done, 0.5), quantile_us(late_hist, done, 0.99),
               worst_late / 1000.0, overruns);
        printf("stub plant (the nominal robot): max |q - xd| %.3g rad, at the end %.3g rad\n",
               max_err, last_err);
        return done == (unsigned long)periods && counts[FTOC_ERR_INPUT] == 0 ? 0 : 1;
    }
}
