/* The machine's scheduling floor on the console loop's own deadlines.
 *
 * A plain C thread that wakes at the same absolute deadlines as the console's loop
 * (epoch + k·period on CLOCK_MONOTONIC) and, like the loop, keeps every tick: after a stall it
 * runs the ticks it missed at once, each late by what it missed, instead of skipping them.
 * Its late ticks (more than a period late) are the stalls of this core at the loop's own
 * deadlines. (Its p50/p99 are not a floor for the loop's: at the loop's priority on the loop's
 * core it also waits for the loop's own tick work.) Built and run by console_load.py:
 *
 *     cc -O2 -o floor floor.c && ./floor EPOCH_NS PERIOD_NS FIRST_K TICKS [PRIORITY [CPU]]
 *
 * Prints FIRST_K, then the lateness of each tick in ns, one per line. PRIORITY is a SCHED_FIFO
 * priority (0: stay SCHED_OTHER); CPU pins the thread (-1: not pinned).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <sched.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc < 5) {
        fprintf(stderr, "usage: %s EPOCH_NS PERIOD_NS FIRST_K TICKS [PRIORITY [CPU]]\n", argv[0]);
        return 2;
    }
    int64_t epoch = strtoll(argv[1], NULL, 10), period = strtoll(argv[2], NULL, 10);
    int64_t first_k = strtoll(argv[3], NULL, 10), n = strtoll(argv[4], NULL, 10);
    int priority = argc > 5 ? atoi(argv[5]) : 0, cpu = argc > 6 ? atoi(argv[6]) : -1;
    if (period <= 0 || n <= 0) {
        fprintf(stderr, "PERIOD_NS and TICKS must be positive\n");
        return 2;
    }
    int64_t *late = malloc((size_t)n * sizeof *late);
    if (late == NULL) {
        fprintf(stderr, "out of memory for %lld ticks\n", (long long)n);
        return 1;
    }
    memset(late, 0, (size_t)n * sizeof *late);  /* touch every page before the first deadline */
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) != 0) {
            fprintf(stderr, "cannot pin to CPU %d: %s\n", cpu, strerror(errno));
            return 1;
        }
    }
    if (priority > 0) {
        struct sched_param sp = {.sched_priority = priority};
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0) {
            fprintf(stderr, "SCHED_FIFO %d refused: %s\n", priority, strerror(errno));
            return 1;
        }
    }
    if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0)
        fprintf(stderr, "mlockall refused: %s (continuing)\n", strerror(errno));
    for (int64_t i = 0; i < n; i++) {
        int64_t deadline = epoch + (first_k + i) * period;
        struct timespec ts = {.tv_sec = deadline / 1000000000, .tv_nsec = deadline % 1000000000};
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
        }
        late[i] = now_ns() - deadline;
    }
    printf("%lld\n", (long long)first_k);
    for (int64_t i = 0; i < n; i++)
        printf("%lld\n", (long long)late[i]);
    free(late);
    return 0;
}
