/*
 * tests/test_arduino_board.py's runner: the arduino family's firmware (twsb_firmware.elf, the
 * bare build) on simavr's ATmega328P at 16 MHz, with an MPU-6050 model on its TWI.
 *
 *   arduino_sim FIRMWARE.elf SECONDS MODE [N] [COUNTS_ADDRESS]
 *
 * MODE: "mpu" a working MPU-6050 (WHO_AM_I 0x68, upright and still: +1 g on z at 4 g, a
 * one-LSB wobble so that no two readings are the same bits); "nack" the same, but its address
 * is not acknowledged at the first N STARTs; "absent" no device on the bus; "vanish" the
 * device stops answering after N ms. Each telemetry line is printed as "<cycle> <line>" (the
 * cycle of its first byte); at the end "counts" and the 8 twsb_i2c_counts_t words read from
 * COUNTS_ADDRESS (the symbol's SRAM address, avr-nm's value less 0x800000) and "resets" (how
 * often the core restarted: a watchdog reset shows as the reset vector reached again) and
 * "stack" (the stack's peak in bytes: RAMEND 0x8FF less the lowest SP seen).
 * simavr's TWI is a message model: START, address, data bytes and STOP arrive as IRQ messages,
 * and the slave answers with ACK or data messages (as simavr's examples/parts/i2c_eeprom.c).
 * simavr 1.6 (Debian 12's) reports an acknowledged SLA+W as TW_MT_DATA_ACK (0x28) instead of
 * TW_MT_SLA_ACK (0x18): its avr_twi.c tests TWI_COND_WRITE, set by the TWDR write of the
 * address itself, where later versions test TWI_COND_ADDR. The firmware follows DS40002061
 * (table 22-2) and takes 0x28 there for a sequence error, so this runner reads TWSR through a
 * hook that gives 0x18 in that one place (after an acknowledged SLA+W, before the next byte).
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "avr_extint.h"
#include "avr_twi.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_io.h"
#include "sim_irq.h"

#define F_CPU_HZ 16000000UL
#define MPU_ADDRESS 0x68u

typedef struct {
    avr_irq_t *irq;
    avr_t *avr;
    int mode;                 /* 0 mpu, 1 nack, 2 absent, 3 vanish */
    unsigned long n;
    unsigned long starts;
    int selected, have_register;
    uint8_t reg;
    uint8_t regs[128];
    unsigned long reads;
    int after_sla_w;          /* an acknowledged SLA+W is the master's last action */
} mpu_t;

static mpu_t *the_mpu;

typedef struct {
    avr_t *avr;
    char line[256];
    size_t length;
    avr_cycle_count_t first;
} uart_t;

static int mpu_answers(mpu_t *m)
{
    switch (m->mode) {
    case 1: return m->starts > m->n;
    case 2: return 0;
    case 3: return m->avr->cycle < (avr_cycle_count_t)m->n * (F_CPU_HZ / 1000u);
    default: return 1;
    }
}

/* A new 14-byte sample at each read from 0x3B: accel (0, 0, +8192) and gyro 0, each with a
 * wobble of one LSB that differs from read to read. */
static void mpu_sample(mpu_t *m)
{
    int16_t v[7] = {0, 0, 8192, 0, 0, 0, 0};
    int i;
    m->reads++;
    for (i = 0; i < 7; i++) {
        if (i == 3) {
            continue; /* temperature */
        }
        v[i] = (int16_t)(v[i] + (int16_t)((m->reads + (unsigned long)i) % 3u) - 1);
        m->regs[0x3B + 2 * i] = (uint8_t)((uint16_t)v[i] >> 8);
        m->regs[0x3B + 2 * i + 1] = (uint8_t)v[i];
    }
}

static void mpu_hook(avr_irq_t *irq, uint32_t value, void *param)
{
    mpu_t *m = param;
    avr_twi_msg_irq_t v;
    (void)irq;
    v.u.v = value;
    m->after_sla_w = 0;
    if (v.u.twi.msg & TWI_COND_STOP) {
        m->selected = 0;
    }
    if (v.u.twi.msg & TWI_COND_START) {
        m->starts++;
        m->selected = 0;
        if ((v.u.twi.addr >> 1) == MPU_ADDRESS && mpu_answers(m)) {
            m->selected = 1;
            if ((v.u.twi.addr & 1u) == 0u) {
                m->have_register = 0;
                m->after_sla_w = 1;
            } else if (m->reg == 0x3Bu) {
                mpu_sample(m);
            }
            avr_raise_irq(m->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
        }
    }
    if (!m->selected) {
        return;
    }
    if (v.u.twi.msg & TWI_COND_WRITE) {
        avr_raise_irq(m->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
        if (!m->have_register) {
            m->reg = v.u.twi.data & 0x7Fu;
            m->have_register = 1;
        } else {
            m->regs[m->reg] = v.u.twi.data;
            m->reg = (uint8_t)((m->reg + 1u) & 0x7Fu);
        }
    }
    if (v.u.twi.msg & TWI_COND_READ) {
        uint8_t data = m->regs[m->reg];
        m->reg = (uint8_t)((m->reg + 1u) & 0x7Fu);
        avr_raise_irq(m->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_READ, v.u.twi.addr, data));
    }
}

/* TWSR as the data sheet has it after an acknowledged SLA+W (simavr 1.6's 0x28 there: above). */
static uint8_t twsr_read(avr_t *avr, avr_io_addr_t addr, void *param)
{
    uint8_t v = avr->data[addr];
    (void)param;
    if (the_mpu->after_sla_w && (v & 0xF8u) == 0x28u) {
        v = (uint8_t)((v & 0x07u) | 0x18u);
    }
    return v;
}

static void uart_hook(avr_irq_t *irq, uint32_t value, void *param)
{
    uart_t *u = param;
    (void)irq;
    if (u->length == 0u) {
        u->first = u->avr->cycle;
    }
    if (value == '\n' || u->length + 1u >= sizeof u->line) {
        u->line[u->length] = '\0';
        printf("%llu %s\n", (unsigned long long)u->first, u->line);
        u->length = 0u;
    } else {
        u->line[u->length++] = (char)value;
    }
}

/* simavr's raw sleep callback usleeps as long as the core sleeps, to keep to real time; the
 * run is paced by its cycles alone, so a sleeping core only moves the cycle count on (which
 * simavr does after this callback): the same cycles and bytes, without the wall-clock wait. */
static void twsb_no_sleep(avr_t *avr, avr_cycle_count_t how_long)
{
    (void)avr;
    (void)how_long;
}

/* simavr (up to 1.7, its bug #465) polls INT0 and INT1 every cycle while their pin is low in
 * the reset's low-level mode, though neither is enabled: D3 is Timer2's OC2B, a PWM pin, so
 * most of a run's cycles. The chip raises nothing there (EIMSK off): neither does simavr
 * without the poll. A watchdog reset turns it on again. */
static void twsb_no_level_poll(avr_t *avr)
{
    avr_extint_set_strict_lvl_trig(avr, 0, 0);
    avr_extint_set_strict_lvl_trig(avr, 1, 0);
}

int main(int argc, char **argv)
{
    static const char *names[2] = {"8>mpu.out", "32<mpu.in"};
    elf_firmware_t firmware;
    avr_t *avr;
    mpu_t mpu;
    uart_t uart;
    uint32_t flags = 0;
    avr_cycle_count_t end;
    unsigned long resets = 0;
    uint16_t sp_min = 0xFFFFu;
    int was_at_reset = 1;
    if (argc < 4) {
        fprintf(stderr, "usage: arduino_sim FIRMWARE.elf SECONDS mpu|nack|absent|vanish [N] [COUNTS]\n");
        return 2;
    }
    memset(&firmware, 0, sizeof firmware);
    if (elf_read_firmware(argv[1], &firmware) != 0) {
        fprintf(stderr, "arduino_sim: cannot read %s\n", argv[1]);
        return 2;
    }
    strcpy(firmware.mmcu, "atmega328p");
    firmware.frequency = F_CPU_HZ;
    avr = avr_make_mcu_by_name(firmware.mmcu);
    if (avr == NULL || avr_init(avr) != 0) {
        fprintf(stderr, "arduino_sim: no atmega328p core\n");
        return 2;
    }
    avr_load_firmware(avr, &firmware);
    avr->frequency = F_CPU_HZ;
    avr->sleep = twsb_no_sleep;
    twsb_no_level_poll(avr);

    memset(&mpu, 0, sizeof mpu);
    mpu.avr = avr;
    mpu.mode = !strcmp(argv[3], "nack") ? 1 : !strcmp(argv[3], "absent") ? 2
             : !strcmp(argv[3], "vanish") ? 3 : 0;
    mpu.n = argc > 4 ? strtoul(argv[4], NULL, 0) : 0u;
    mpu.regs[0x75] = 0x68u; /* WHO_AM_I */
    the_mpu = &mpu;
    avr_register_io_read(avr, 0xB9u, twsr_read, NULL); /* TWSR */
    mpu.irq = avr_alloc_irq(&avr->irq_pool, 0, 2, names);
    avr_irq_register_notify(mpu.irq + TWI_IRQ_OUTPUT, mpu_hook, &mpu);
    avr_connect_irq(mpu.irq + TWI_IRQ_INPUT, avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT));
    avr_connect_irq(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT), mpu.irq + TWI_IRQ_OUTPUT);

    memset(&uart, 0, sizeof uart);
    uart.avr = avr;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags); /* no console echo, no poll sleep */
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_hook, &uart);

    end = (avr_cycle_count_t)(atof(argv[2]) * (double)F_CPU_HZ);
    while (avr->cycle < end) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "arduino_sim: the core stopped (state %d) at pc 0x%04x\n", state, avr->pc);
            break;
        }
        if (avr->pc == 0u && !was_at_reset) {
            resets++;
            twsb_no_level_poll(avr);
        }
        was_at_reset = avr->pc == 0u;
        {
            uint16_t sp = (uint16_t)(avr->data[0x5D] | (avr->data[0x5E] << 8)); /* SPL, SPH */
            if (sp < sp_min && sp > 0x100u) {
                sp_min = sp;
            }
        }
    }
    if (argc > 5) {
        uint16_t address = (uint16_t)strtoul(argv[5], NULL, 0);
        int i;
        printf("counts");
        for (i = 0; i < 8; i++) {
            const uint8_t *b = &avr->data[address + 4 * i];
            printf(" %lu", (unsigned long)b[0] | (unsigned long)b[1] << 8
                   | (unsigned long)b[2] << 16 | (unsigned long)b[3] << 24);
        }
        printf("\n");
    }
    printf("resets %lu\n", resets);
    printf("stack %u\n", (unsigned)(0x8FFu - sp_min)); /* RAMEND less the lowest SP */
    printf("cycles %llu\n", (unsigned long long)avr->cycle);
    return 0;
}
