/* The firmware core natively on a pty, on the host HAL's simulated board and the host's
 * monotonic clock: the same C as on the ATmega2560, without simavr (a quicker partner for
 * the host driver; no step interrupt, no UART timing, no AVR arithmetic).
 *
 *   build/fw-pty [--link PATH]     prints "pty: /dev/pts/N" (and "link: PATH")
 *
 * Runs until SIGINT/SIGTERM. */
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../core/fw.h"
#include "hal_host.h"

static int master_fd = -1;
static volatile sig_atomic_t stop_requested;

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

/* Frames go straight to the pty; a host that does not read drops them (like a UART). */
static void write_frame(const uint8_t *frame, uint16_t len)
{
    if (write(master_fd, frame, len) < 0 && errno != EAGAIN)
        stop_requested = 1;
}

static uint64_t monotonic_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

static int open_master(const char *link)
{
    master_fd = posix_openpt(O_RDWR | O_NOCTTY);
    if (master_fd < 0 || grantpt(master_fd) != 0 || unlockpt(master_fd) != 0)
        return -1;
    struct termios tio;
    tcgetattr(master_fd, &tio);
    cfmakeraw(&tio);
    tcsetattr(master_fd, TCSANOW, &tio);
    fcntl(master_fd, F_SETFL, fcntl(master_fd, F_GETFL) | O_NONBLOCK);
    const char *slave = ptsname(master_fd);
    if (!slave)
        return -1;
    if (link) {
        unlink(link);
        if (symlink(slave, link) != 0)
            return -1;
    }
    printf("pty: %s\n", slave);
    if (link)
        printf("link: %s\n", link);
    fflush(stdout);
    return 0;
}

/* Brings the simulated board's clock up to now (integrating the step rates), then runs
 * every job that is due. */
static void catch_up(fw_t *fw, uint64_t t0_us)
{
    uint64_t now = monotonic_us() - t0_us;
    uint32_t lag = (uint32_t)now - hal_host.now_us;
    while (lag > 0) { /* in ≤ 50 µs steps, as the AVR's step tick would */
        uint32_t dt = lag < 50 ? lag : 50;
        hal_host_advance(dt);
        lag -= dt;
        while (fw_poll(fw))
            ;
    }
}

int main(int argc, char **argv)
{
    const char *link = NULL;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--link") && i + 1 < argc)
            link = argv[++i];
        else {
            fprintf(stderr, "usage: %s [--link PATH]\n", argv[0]);
            return 2;
        }
    }
    hal_host_reset(write_frame);
    if (open_master(link) != 0) {
        fprintf(stderr, "fw-pty: cannot open a pty: %s\n", strerror(errno));
        return 1;
    }
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    signal(SIGPIPE, SIG_IGN);
    static fw_t fw;
    uint64_t t0 = monotonic_us();
    fw_init(&fw, true);
    while (!stop_requested) {
        struct pollfd pfd = {master_fd, POLLIN, 0};
        poll(&pfd, 1, 1); /* wake at least every 1 ms: the tick */
        catch_up(&fw, t0);
        uint8_t buf[256];
        ssize_t n = read(master_fd, buf, sizeof buf);
        for (ssize_t i = 0; i < n; i++)
            fw_rx_byte(&fw, buf[i]);
    }
    if (link)
        unlink(link);
    return 0;
}
