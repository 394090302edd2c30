/*
 * graspilc-simavr: the unmodified graspilc hand firmware (an Arduino Uno ELF) on simavr's
 * ATmega328P, with its UART on a pseudo-terminal and its pins wired to a controller process.
 *
 *   graspilc-simavr [--speed X] FIRMWARE.elf
 *
 * UART0 is served on a pty whose path is announced on stdout. Opening the pty resets the
 * chip, as an Uno's DTR line does. The controller (graspilc.hands.simavr) speaks a line
 * protocol on stdin/stdout:
 *
 *   harness -> controller
 *     port PATH                     the pty to open, once at start
 *     reset US CAUSE                the chip reset at simulated time US (power, host, watchdog)
 *     host US open|closed           a host opened or closed the pty
 *     tick US W0..W4 LO0..LO4 HI0..HI4 N [PIN RISE_US WIDTH_US]...
 *                                   the firmware started reading its FSRs (a new sample):
 *                                   last servo pulse width on D3 D5 D6 D9 D10 (us), the
 *                                   shortest and longest since the previous tick, pulses seen,
 *                                   then each of those pulses (the first MAX_LOG): its pin
 *                                   (0..4), when it rose and how wide it was (us).
 *                                   The chip waits for the answer "adc":
 *   controller -> harness
 *     adc MV0..MV4                  voltages on A0..A4 (mV) for this sample
 *     hang                          freeze the CPU (interrupts off, no instruction retires),
 *                                   as firmware stuck in a loop; only a reset ends it
 *     quit                          stop; prints "stats CYCLES WALL_S CPU_S" and exits 0
 *
 * Speed (measured facts, simavr 1.6): a low INT1 pin (D3 is the thumb's servo) makes simavr
 * poll the pin every cycle even with EIMSK = 0, so strict level triggering is switched off
 * after every reset; the WDR of every loop() is an ioctl that walks the I/O modules, so
 * the watchdog module is moved to the front of that list; the UART's console echo and
 * sleep-on-poll flags are switched off. A reset clears the cycle timers, so they are
 * registered again from the reset hook; resets and the hang are done between instructions
 * by swapping avr->run, never inside a timer callback.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_extint.h>
#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_io.h>
#include <sim_irq.h>
#include <sim_time.h>

#define N_SERVOS 5
#define MAX_LOG 32             /* pulses logged per tick: 15 in a 56.8 ms period */
#define POLL_US 100
#define TICK_GAP_US 2000       /* an ADC conversion after this long idle starts a sample */
#define MAX_DEBT_NS 50000000LL /* pacing: behind wall time by more than this is forgiven */
#define UCSR0B 0xC1
#define RXEN0 4

static const char SERVO_PORTS[N_SERVOS] = {'D', 'D', 'D', 'B', 'B'}; /* D3 D5 D6 D9 D10 */
static const int SERVO_BITS[N_SERVOS] = {3, 5, 6, 1, 2};

static struct {
  avr_t *avr;
  avr_run_t run;       /* the core's own run function */
  double speed;        /* simulated / wall time; 0: as fast as possible */
  int master;          /* pty master */
  int host;            /* a host has the pty open */
  int xon;             /* the UART's receive fifo has room */
  const char *cause;   /* of the reset being done; NULL: the watchdog's */
  int hung;
  int quit;
  avr_irq_t *adc;      /* ADC input IRQs */
  avr_irq_t *uart;     /* UART IRQs */
  avr_cycle_count_t last_adc;
  avr_cycle_count_t rise[N_SERVOS];
  double width[N_SERVOS], lo[N_SERVOS], hi[N_SERVOS];
  long pulses;
  int n_log;
  struct { int pin; double rise_us, width_us; } log[MAX_LOG];
  struct timespec wall0;
  long long debt_ns;   /* wall time forgiven by the pacing */
  char in[4096];       /* controller input not yet parsed */
  size_t in_len;
  unsigned char rx[512];  /* host bytes read from the pty, not yet in the UART */
  size_t rx_len, rx_pos;
} g;

static double now_us(void) { return (double)g.avr->cycle * 1e6 / g.avr->frequency; }

static long long wall_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (long long)(t.tv_sec - g.wall0.tv_sec) * 1000000000LL + (t.tv_nsec - g.wall0.tv_nsec);
}

static void say(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void say(const char *fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  vprintf(fmt, ap);
  va_end(ap);
  fflush(stdout);
}

/* One line from the controller into buf; blocking if wait, else only if one is complete. */
static int read_line(char *buf, size_t size, int wait) {
  for (;;) {
    char *nl = memchr(g.in, '\n', g.in_len);
    if (nl) {
      size_t n = (size_t)(nl - g.in);
      if (n >= size) n = size - 1;
      memcpy(buf, g.in, n);
      buf[n] = 0;
      g.in_len -= (size_t)(nl - g.in) + 1;
      memmove(g.in, nl + 1, g.in_len);
      return 1;
    }
    struct pollfd p = {0, POLLIN, 0};
    if (poll(&p, 1, wait ? -1 : 0) <= 0) return 0;
    ssize_t r = read(0, g.in + g.in_len, sizeof g.in - g.in_len);
    if (r <= 0) { /* the controller is gone: nothing drives the pins any more */
      g.quit = 1;
      return 0;
    }
    g.in_len += (size_t)r;
    if (g.in_len == sizeof g.in) g.in_len = 0; /* a line this long is garbage */
  }
}

static void handle_command(const char *line) {
  if (strcmp(line, "hang") == 0) {
    g.hung = 1;
    say("hang %.1f\n", now_us());
  } else if (strcmp(line, "quit") == 0) {
    g.quit = 1;
  } else if (line[0]) {
    fprintf(stderr, "graspilc-simavr: unknown command '%s'\n", line);
  }
}

/* --- servo pulses: edges of the five signal pins --- */

static void pin_hook(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  const int i = (int)(intptr_t)param;
  if (value) {
    g.rise[i] = g.avr->cycle;
  } else if (g.rise[i]) {
    const double w = (double)(g.avr->cycle - g.rise[i]) * 1e6 / g.avr->frequency;
    g.width[i] = w;
    if (w < g.lo[i]) g.lo[i] = w;
    if (w > g.hi[i]) g.hi[i] = w;
    if (g.n_log < MAX_LOG) {
      g.log[g.n_log].pin = i;
      g.log[g.n_log].rise_us = (double)g.rise[i] * 1e6 / g.avr->frequency;
      g.log[g.n_log].width_us = w;
      ++g.n_log;
    }
    g.rise[i] = 0;
    ++g.pulses;
  }
}

/* --- FSR inputs: one question to the controller per sample --- */

static void adc_trigger_hook(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)value, (void)param;
  const avr_cycle_count_t gap = avr_usec_to_cycles(g.avr, TICK_GAP_US);
  const int fresh = g.last_adc == 0 || g.avr->cycle - g.last_adc > gap;
  g.last_adc = g.avr->cycle;
  if (!fresh) return;
  printf("tick %.1f", now_us());
  for (int i = 0; i < N_SERVOS; ++i) printf(" %.4f", g.width[i]);
  for (int i = 0; i < N_SERVOS; ++i) printf(" %.4f", g.lo[i] > 1e8 ? 0.0 : g.lo[i]);
  for (int i = 0; i < N_SERVOS; ++i) printf(" %.4f", g.hi[i]);
  printf(" %ld", g.pulses);
  for (int k = 0; k < g.n_log; ++k)
    printf(" %d %.1f %.4f", g.log[k].pin, g.log[k].rise_us, g.log[k].width_us);
  printf("\n");
  fflush(stdout);
  for (int i = 0; i < N_SERVOS; ++i) g.lo[i] = 1e9, g.hi[i] = 0;
  g.pulses = 0;
  g.n_log = 0;
  char line[256];
  while (!g.quit && read_line(line, sizeof line, 1)) {
    unsigned mv[N_SERVOS];
    if (sscanf(line, "adc %u %u %u %u %u", &mv[0], &mv[1], &mv[2], &mv[3], &mv[4]) == 5) {
      for (int i = 0; i < N_SERVOS; ++i) avr_raise_irq(g.adc + ADC_IRQ_ADC0 + i, mv[i]);
      return;
    }
    handle_command(line);
  }
}

/* --- UART0 <-> pty --- */

static void uart_out_hook(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)param;
  if (!g.host) return; /* nobody listening: a real UART's bytes are lost too */
  const unsigned char b = (unsigned char)value;
  if (write(g.master, &b, 1) < 0 && errno != EAGAIN) g.host = 0;
}

static void uart_xon_hook(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)value, (void)param;
  g.xon = 1;
}

static void uart_xoff_hook(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)param;
  if (value) g.xon = 0;
}

static void reset_run(avr_t *avr) {
  avr->run = g.run;
  avr_reset(avr);
}

static void hang_run(avr_t *avr) {
  if (!g.hung) { /* a reset ended the hang */
    avr->run = g.run;
    g.run(avr);
    return;
  }
  /* cli; rjmp . : time passes, timers and the watchdog run, no instruction retires */
  const avr_cycle_count_t next = avr_cycle_timer_process(avr);
  avr->cycle += next ? next : 1;
}

static void poll_pty(void) {
  struct pollfd p = {g.master, POLLIN, 0};
  poll(&p, 1, 0);
  const int open_now = !(p.revents & POLLHUP);
  if (open_now != g.host) {
    g.host = open_now;
    g.rx_len = g.rx_pos = 0;
    say("host %.1f %s\n", now_us(), open_now ? "open" : "closed");
    if (open_now) { /* DTR: the Uno resets when the port opens */
      g.cause = "host";
      g.avr->run = reset_run;
      return;
    }
  }
  if (!g.host) return;
  if (g.rx_pos == g.rx_len && (p.revents & POLLIN)) {
    ssize_t r = read(g.master, g.rx, sizeof g.rx);
    g.rx_pos = 0;
    g.rx_len = r > 0 ? (size_t)r : 0;
  }
  /* Only once the firmware enabled its receiver, so the host's first bytes wait in the pty. */
  while (g.rx_pos < g.rx_len && g.xon && (g.avr->data[UCSR0B] & (1 << RXEN0)))
    avr_raise_irq(g.uart + UART_IRQ_INPUT, g.rx[g.rx_pos++]);
}

static void pace(void) {
  if (g.speed <= 0) return;
  const long long due = (long long)(now_us() * 1000.0 / g.speed) + g.debt_ns;
  const long long ahead = due - wall_ns();
  if (ahead > 0) {
    struct timespec t = {ahead / 1000000000LL, ahead % 1000000000LL};
    nanosleep(&t, NULL);
  } else if (-ahead > MAX_DEBT_NS) {
    g.debt_ns -= ahead; /* a slow stretch (the model, the machine): do not burst after it */
  }
}

static avr_cycle_count_t poll_timer(avr_t *avr, avr_cycle_count_t when, void *param) {
  (void)param;
  char line[256];
  while (read_line(line, sizeof line, 0)) handle_command(line);
  if (g.quit) {
    avr->state = cpu_Done;
    return 0;
  }
  if (g.hung && avr->run == g.run) avr->run = hang_run;
  poll_pty();
  pace();
  return when + avr_usec_to_cycles(avr, POLL_US);
}

static avr_cycle_count_t after_reset(avr_t *avr, avr_cycle_count_t when, void *param) {
  (void)when, (void)param;
#ifndef NO_SPEED_FIXES
  avr_extint_set_strict_lvl_trig(avr, 0, 0);
  avr_extint_set_strict_lvl_trig(avr, 1, 0);
#endif
  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  return 0;
}

/* Runs inside avr_reset, after the cycle timers were cleared, before the modules reset. */
static void reset_hook(avr_t *avr) {
  say("reset %.1f %s\n", now_us(), g.cause ? g.cause : "watchdog");
  g.cause = NULL;
  g.hung = 0;
  g.last_adc = 0;
  for (int i = 0; i < N_SERVOS; ++i) g.rise[i] = 0;
  avr_cycle_timer_register(avr, 1, after_reset, NULL);
  avr_cycle_timer_register_usec(avr, POLL_US, poll_timer, NULL);
}

/* The WDR of every loop() walks the module list until the watchdog answers: put it first. */
static void watchdog_first(avr_t *avr) {
#ifdef NO_SPEED_FIXES /* benchmarks/bench_simavr.py measures the harness without its fixes */
  return;
#endif
  avr_io_t **link = &avr->io_port;
  while (*link && strcmp((*link)->kind, "watchdog") != 0) link = &(*link)->next;
  if (!*link || *link == avr->io_port) return;
  avr_io_t *wd = *link;
  *link = wd->next;
  wd->next = avr->io_port;
  avr->io_port = wd;
}

static void stop(int sig) {
  (void)sig;
  g.quit = 1;
}

int main(int argc, char **argv) {
  const char *elf = NULL;
  g.speed = 1.0;
  for (int i = 1; i < argc; ++i) {
    if (strcmp(argv[i], "--speed") == 0 && i + 1 < argc) {
      g.speed = atof(argv[++i]);
    } else if (argv[i][0] != '-' && !elf) {
      elf = argv[i];
    } else {
      elf = NULL;
      break;
    }
  }
  if (!elf) {
    fprintf(stderr, "usage: graspilc-simavr [--speed X] FIRMWARE.elf (speed 0: unpaced)\n");
    return 2;
  }
  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  const int out = dup(1); /* the ELF loader chats on stdout, which is the controller's */
  dup2(2, 1);
  const int bad = elf_read_firmware(elf, &fw);
  dup2(out, 1);
  close(out);
  if (bad) {
    fprintf(stderr, "graspilc-simavr: cannot read the ELF %s; build it with make -C firmware\n",
            elf);
    return 2;
  }
  strcpy(fw.mmcu, "atmega328p");
  fw.frequency = 16000000;
  fw.vcc = fw.avcc = fw.aref = 5000; /* or the ADC scales against 3.3 V */
  avr_t *avr = avr_make_mcu_by_name(fw.mmcu);
  if (!avr || avr_init(avr) != 0) {
    fprintf(stderr, "graspilc-simavr: simavr has no %s core\n", fw.mmcu);
    return 2;
  }
  g.avr = avr;
  avr->log = LOG_ERROR;
  avr_load_firmware(avr, &fw);
  avr->vcc = avr->avcc = avr->aref = 5000;
  watchdog_first(avr);

  struct termios tio;
  int slave;
  char path[256];
  if (openpty(&g.master, &slave, path, NULL, NULL) != 0) {
    perror("graspilc-simavr: openpty");
    return 2;
  }
  tcgetattr(slave, &tio);
  cfmakeraw(&tio);
  tcsetattr(slave, TCSANOW, &tio);
  close(slave); /* keep only the master: POLLHUP tells whether a host has the slave open */
  fcntl(g.master, F_SETFL, fcntl(g.master, F_GETFL) | O_NONBLOCK);

  for (int i = 0; i < N_SERVOS; ++i) {
    avr_irq_t *pin = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(SERVO_PORTS[i]), SERVO_BITS[i]);
    avr_irq_register_notify(pin, pin_hook, (void *)(intptr_t)i);
    g.lo[i] = 1e9;
  }
  g.adc = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, 0);
  avr_irq_register_notify(g.adc + ADC_IRQ_OUT_TRIGGER, adc_trigger_hook, NULL);
  g.uart = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), 0);
  avr_irq_register_notify(g.uart + UART_IRQ_OUTPUT, uart_out_hook, NULL);
  avr_irq_register_notify(g.uart + UART_IRQ_OUT_XON, uart_xon_hook, NULL);
  avr_irq_register_notify(g.uart + UART_IRQ_OUT_XOFF, uart_xoff_hook, NULL);

  signal(SIGINT, stop);
  signal(SIGTERM, stop);
  signal(SIGPIPE, SIG_IGN);
  clock_gettime(CLOCK_MONOTONIC, &g.wall0);
  g.run = avr->run;
  avr->reset = reset_hook;
  g.cause = "power";
  avr_reset(avr);
  say("port %s\n", path);

  int state = cpu_Running;
  while (!g.quit && state != cpu_Done && state != cpu_Crashed) state = avr_run(avr);
  struct timespec cpu;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &cpu);
  say("stats %llu %.3f %.3f\n", (unsigned long long)avr->cycle, wall_ns() / 1e9,
      cpu.tv_sec + cpu.tv_nsec / 1e9);
  if (state == cpu_Crashed) {
    fprintf(stderr, "graspilc-simavr: the AVR core crashed at pc 0x%x\n", avr->pc);
    return 1;
  }
  return 0;
}
