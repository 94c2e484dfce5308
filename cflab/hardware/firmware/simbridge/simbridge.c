/*
 * simbridge: run the cflab UNO firmware in simavr (ATmega328P, 16 MHz), bridge its UART0 to a
 * host pseudo-terminal and log what the firmware does to the outside world.
 *
 * Usage: simbridge FIRMWARE.hex EVENTS.log [SPEED]
 *
 *   FIRMWARE.hex  Intel-hex image (text + data) as produced by avr-objcopy; loaded into flash at 0,
 *                 so the C runtime copies .data itself (no AVR_MCU() section, no ELF loader).
 *   EVENTS.log    Written and flushed line by line, one event per line:
 *                   <cycle> <NAME> <value>   a watched register changed (value in hex)
 *                   <cycle> RX <hex bytes>   a complete line ('\n' included) the firmware received
 *                   <cycle> TX <hex bytes>   a complete line the firmware transmitted
 *                 Watched registers: PORTB PORTD DDRB DDRD TCCR0A OCR0A OCR0B (sampled after every
 *                 instruction, so a 5 us STEP pulse shows as two PORTx events).
 *   SPEED         Simulated seconds per wall-clock second (default 1: real time, so the firmware's
 *                 millis() watchdog and the host's timeouts run on the same clock); 0 = unthrottled.
 *
 * stdout: "PTY <slave path>" once the pty is ready, "CYCLE <n>" on exit.
 * SIGTERM/SIGINT stop the simulation cleanly.
 */
#include <errno.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_hex.h"
#include "sim_irq.h"
#include "uart_pty.h"

#define F_CPU_HZ 16000000UL
#define THROTTLE_CYCLES 8000 /* re-sync with the wall clock every 0.5 ms of simulated time */

static volatile sig_atomic_t stop_requested = 0;
static void on_signal(int sig) { (void)sig; stop_requested = 1; }

static FILE *events;
static avr_t *avr;
static uart_pty_t uart_pty;

struct watch { const char *name; uint16_t addr; uint8_t last; };
/* ATmega328P data-space addresses. */
static struct watch watches[] = {
	{"PORTB", 0x25, 0}, {"PORTD", 0x2B, 0}, {"DDRB", 0x24, 0}, {"DDRD", 0x2A, 0},
	{"TCCR0A", 0x44, 0}, {"OCR0A", 0x47, 0}, {"OCR0B", 0x48, 0},
};
#define N_WATCH (sizeof(watches) / sizeof(watches[0]))

struct linebuf { const char *tag; uint8_t buf[256]; size_t len; };
static struct linebuf rx_line = {"RX", {0}, 0}, tx_line = {"TX", {0}, 0};

static void line_byte(struct linebuf *lb, uint8_t b) {
	if (lb->len < sizeof(lb->buf)) lb->buf[lb->len++] = b;
	if (b == '\n' || lb->len == sizeof(lb->buf)) {
		fprintf(events, "%llu %s ", (unsigned long long)avr->cycle, lb->tag);
		for (size_t i = 0; i < lb->len; i++) fprintf(events, "%02x", lb->buf[i]);
		fputc('\n', events);
		fflush(events);
		lb->len = 0;
	}
}

static void uart_in_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
	(void)irq; (void)param;
	line_byte(&rx_line, (uint8_t)value);
}

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
	(void)irq; (void)param;
	line_byte(&tx_line, (uint8_t)value);
}

static void check_watches(int force) {
	for (size_t i = 0; i < N_WATCH; i++) {
		uint8_t v = avr->data[watches[i].addr];
		if (force || v != watches[i].last) {
			watches[i].last = v;
			fprintf(events, "%llu %s %02x\n", (unsigned long long)avr->cycle, watches[i].name, v);
			fflush(events);
		}
	}
}

static double wall_s(void) {
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
	if (argc < 3) {
		fprintf(stderr, "usage: %s FIRMWARE.hex EVENTS.log [SPEED]\n", argv[0]);
		return 2;
	}
	double speed = argc > 3 ? atof(argv[3]) : 1.0;
	events = fopen(argv[2], "w");
	if (!events) {
		fprintf(stderr, "simbridge: cannot open %s: %s\n", argv[2], strerror(errno));
		return 1;
	}
	uint32_t size = 0, start = 0;
	uint8_t *image = read_ihex_file(argv[1], &size, &start);
	if (!image) {
		fprintf(stderr, "simbridge: cannot read %s\n", argv[1]);
		return 1;
	}
	avr = avr_make_mcu_by_name("atmega328p");
	if (!avr) {
		fprintf(stderr, "simbridge: simavr has no atmega328p core\n");
		return 1;
	}
	avr_init(avr);
	avr->frequency = F_CPU_HZ;
	if (start + size > avr->flashend + 1) {
		fprintf(stderr, "simbridge: image of %u bytes does not fit the flash\n", size);
		return 1;
	}
	memcpy(avr->flash + start, image, size);
	free(image);
	avr->pc = 0;
	avr->codeend = avr->flashend;

	uart_pty_init(avr, &uart_pty);
	uart_pty_connect(&uart_pty, '0');
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT),
	                        uart_in_hook, NULL);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
	                        uart_out_hook, NULL);

	signal(SIGTERM, on_signal);
	signal(SIGINT, on_signal);
	signal(SIGPIPE, SIG_IGN);

	check_watches(1);
	printf("PTY %s\n", uart_pty.pty.slavename);
	fflush(stdout);

	double t0 = wall_s();
	avr_cycle_count_t next_sync = THROTTLE_CYCLES;
	int state = cpu_Running;
	while (!stop_requested) {
		state = avr_run(avr);
		if (state == cpu_Done || state == cpu_Crashed) break;
		check_watches(0);
		if (speed > 0 && avr->cycle >= next_sync) {
			next_sync = avr->cycle + THROTTLE_CYCLES;
			double ahead = (double)avr->cycle / (F_CPU_HZ * speed) - (wall_s() - t0);
			if (ahead < -0.02) t0 += -0.02 - ahead; /* fell behind: do not burst to catch up */
			if (ahead > 0) {
				struct timespec ts = {(time_t)ahead, (long)((ahead - (time_t)ahead) * 1e9)};
				nanosleep(&ts, NULL);
			}
		}
	}
	fprintf(events, "%llu END %s\n", (unsigned long long)avr->cycle,
	        state == cpu_Crashed ? "crashed" : (state == cpu_Done ? "done" : "stopped"));
	fclose(events);
	printf("CYCLE %llu\n", (unsigned long long)avr->cycle);
	fflush(stdout);
	/* uart_pty_stop() can block joining its thread; the process is ending anyway. */
	_exit(state == cpu_Crashed ? 3 : 0);
}
