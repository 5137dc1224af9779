/*
 * A register-level model of the stm32f4 firmware's I2C bus, for tests/test_i2c.py: the I2C
 * peripheral as RM0090 27.3.3 describes its master (START/SB, address/ADDR, transmitter
 * TXE/BTF, receiver RXNE/BTF with the ACK bit and the shift register, STOP pending until it
 * is on the bus, SR1's rc_w0 error flags, SWRST), an MPU-6050 answering on it, the SCL and SDA
 * pins as GPIO for a bus clear (SCL clocks counted, START and STOP seen on the lines), and the
 * DWT cycle counter, which advances with every access the driver makes.
 *
 * Built with the generated twsb_drivers.c, twsb_board.c and twsb_safety.c, -DTWSB_FAKE_REGISTERS
 * -DTWSB_FAKE_BUS: the driver's TWSB_READ / TWSB_WRITE accesses come to twsb_fake_read and
 * twsb_fake_write below. Faults to inject and what was seen: fake_set / fake_get by name. A
 * driver that reads in the background (imu.read = "interrupt") gets its interrupts from
 * fake_interrupts, the NVIC's part.
 */
#include <stddef.h>
#include <string.h>
#include "twsb_board.h"
#include "twsb_stm32f4.h"

uint32_t twsb_fake_periph[0x80000u / 4u];
uint32_t twsb_fake_core[0x100000u / 4u];
twsb_app_t twsb_app;
void twsb_app_step(void) {}
void twsb_app_overrun(void) {}

#define I2C_BASE 0x40005400u
#define GPIO_BASE 0x40020000u
#define CYCCNT 0xE0001004u

typedef struct {
    /* set by the test */
    int address;          /* the MPU-6050's 7-bit address */
    int nack_address;     /* NACK this many of the next address bytes */
    int arlo;             /* lose arbitration at this many of the next STARTs */
    int berr;             /* a misplaced START/STOP during this many of the next bytes sent */
    int hold_sda;         /* a slave holds SDA low until this many SCL clocks (bus busy) */
    int hang;             /* a slave holds SCL low: nothing on the bus completes */
    int access_cycles;    /* CPU cycles per register access */
    int byte_cycles;      /* cycles a byte takes on the bus (9 clocks) */
    int stop_accesses;    /* accesses a STOP stays pending in CR1 */
    int scl_port, scl_pin, sda_port, sda_pin;
    /* seen */
    int starts, stops, scl_clocks, line_starts, line_stops;
    int cr1_while_stop_pending, acked_last, unread_bytes, misuse, resets;
    int first_start_cycle;
} fake_bus_t;

static fake_bus_t bus;
static uint8_t mpu[128];         /* the MPU-6050's registers */
static uint8_t pointer;          /* its register pointer */

/* the peripheral's state beyond its registers */
enum { IDLE, ADDRESS, TX_ADDR, TX, RX_ADDR, RX };
static int phase, sr1_read, first_tx_byte, stop_countdown, rx_more, last_acked;
static uint32_t cr1, sr1, msl, shift_full;
static uint8_t dr, shift;

static uint32_t *periph(uint32_t address) { return &twsb_fake_periph[(address - 0x40000000u) / 4u]; }
static uint32_t *core(uint32_t address) { return &twsb_fake_core[(address - 0xE0000000u) / 4u]; }

void fake_clear(void)
{
    memset(twsb_fake_periph, 0, sizeof twsb_fake_periph);
    memset(twsb_fake_core, 0, sizeof twsb_fake_core);
    memset(&twsb_board, 0, sizeof twsb_board);
    memset(&twsb_i2c_counts, 0, sizeof twsb_i2c_counts);
    memset(&bus, 0, sizeof bus);
    memset(mpu, 0, sizeof mpu);
    bus.address = 0x68;
    bus.access_cycles = 20;
    bus.stop_accesses = 6;
    bus.scl_port = 1, bus.scl_pin = 6, bus.sda_port = 1, bus.sda_pin = 9;  /* PB6, PB9 */
    bus.first_start_cycle = -1;
    mpu[0x75] = 0x68;
    phase = IDLE, sr1_read = 0, stop_countdown = 0, rx_more = 0, last_acked = 0;
    cr1 = sr1 = msl = shift_full = 0u;
    pointer = 0u;
}

static int *field(const char *name)
{
    static const struct { const char *name; size_t offset; } fields[] = {
#define F(x) { #x, offsetof(fake_bus_t, x) }
        F(address), F(nack_address), F(arlo), F(berr), F(hold_sda), F(hang), F(access_cycles),
        F(byte_cycles), F(stop_accesses), F(scl_port), F(scl_pin), F(sda_port), F(sda_pin),
        F(starts), F(stops), F(scl_clocks), F(line_starts), F(line_stops),
        F(cr1_while_stop_pending), F(acked_last), F(unread_bytes), F(misuse), F(resets),
        F(first_start_cycle),
#undef F
    };
    size_t i;
    for (i = 0; i < sizeof fields / sizeof fields[0]; i++) {
        if (strcmp(fields[i].name, name) == 0) {
            return (int *)((char *)&bus + fields[i].offset);
        }
    }
    return NULL;
}

int fake_get(const char *name) { int *f = field(name); return f ? *f : -999999; }
int fake_set(const char *name, int value) { int *f = field(name); if (!f) return -1; *f = value; return 0; }
uint8_t *fake_mpu(void) { return mpu; }
uint32_t *fake_periph(uint32_t address) { return periph(address); }
uint32_t fake_cycles(void) { return *core(CYCCNT); }

static void spend(int cycles) { *core(CYCCNT) += (uint32_t)cycles; }

static int busy(void)
{
    return msl != 0u || bus.hold_sda > 0 || bus.hang;
}

/* The STOP condition on the bus: the master lets go (BUSY drops); CR1's STOP bit clears three
 * accesses later (RM0090 does not order the two: the model takes the order that needs the wait). */
static void stop_now(void)
{
    if (phase == RX && last_acked) {
        bus.acked_last++;     /* a master receiver must NACK its last byte */
    }
    msl = 0u;
    phase = IDLE;
    rx_more = 0;
    bus.stops++;
}

/* Bytes from the slave while the receiver has room: DR first, then the shift register (BTF,
 * SCL held low); each acknowledged with the ACK bit as it is then; a NACK ends the slave's
 * sending, and a STOP set goes out after the byte. */
static void receive(void)
{
    while (phase == RX && rx_more && !bus.hang && !(shift_full && (sr1 & TWSB_I2C_SR1_RXNE))
           && !(cr1 & TWSB_I2C_CR1_STOP)) {
        uint8_t byte = mpu[pointer++ & 0x7Fu];
        spend(bus.byte_cycles);
        if (!(sr1 & TWSB_I2C_SR1_RXNE)) {
            dr = byte;
            sr1 |= TWSB_I2C_SR1_RXNE;
        } else {
            shift = byte;
            shift_full = 1u;
            sr1 |= TWSB_I2C_SR1_BTF;
        }
        last_acked = (cr1 & TWSB_I2C_CR1_ACK) != 0u;
        rx_more = last_acked;
    }
    if ((cr1 & TWSB_I2C_CR1_STOP) && msl && stop_countdown == 0) {
        stop_countdown = bus.stop_accesses > 4 ? bus.stop_accesses : 4;
    }
}

static void reset_peripheral(void)
{
    phase = IDLE, sr1_read = 0, stop_countdown = 0, rx_more = 0, last_acked = 0;
    cr1 = sr1 = msl = shift_full = 0u;
    bus.resets++;
}

static void write_cr1(uint32_t value)
{
    uint32_t old = cr1;
    if (stop_countdown > 0) {
        bus.cr1_while_stop_pending++;         /* RM0090 27.6.1: no CR1 write until STOP clears */
    }
    if (value & TWSB_I2C_CR1_SWRST) {
        reset_peripheral();
        cr1 = TWSB_I2C_CR1_SWRST;
        return;
    }
    cr1 = value;
    if (!(value & TWSB_I2C_CR1_PE)) {
        cr1 = value & ~(TWSB_I2C_CR1_START | TWSB_I2C_CR1_STOP);
        msl = 0u;
        phase = IDLE;
        return;
    }
    if ((value & TWSB_I2C_CR1_START) && !(old & TWSB_I2C_CR1_START)) {
        if (bus.hang || (!msl && bus.hold_sda > 0)) {
            return;                           /* the bus is held: START waits, SB never comes */
        }
        cr1 &= ~TWSB_I2C_CR1_START;
        if (bus.arlo > 0) {
            bus.arlo--;
            sr1 |= TWSB_I2C_SR1_ARLO;        /* another master won: back to slave mode */
            msl = 0u;
            phase = IDLE;
            return;
        }
        if (shift_full || (sr1 & TWSB_I2C_SR1_RXNE)) {
            bus.unread_bytes++;               /* a new transfer with received bytes never read */
        }
        sr1 = (sr1 & 0xFF00u) | TWSB_I2C_SR1_SB;
        msl = 1u;
        phase = ADDRESS;
        shift_full = 0u;
        bus.starts++;
        if (bus.first_start_cycle < 0) {
            bus.first_start_cycle = (int)fake_cycles();
        }
    }
    receive();
}

static void write_dr(uint32_t value)
{
    uint8_t byte = (uint8_t)value;
    if (bus.hang) {
        return;
    }
    if (phase == ADDRESS && (sr1 & TWSB_I2C_SR1_SB)) {
        if (!sr1_read) {
            bus.misuse++;                    /* SB clears on an SR1 read then a DR write */
        }
        sr1 &= ~TWSB_I2C_SR1_SB;
        spend(bus.byte_cycles);
        if (bus.nack_address > 0 || (byte >> 1) != bus.address) {
            if (bus.nack_address > 0) {
                bus.nack_address--;
            }
            sr1 |= TWSB_I2C_SR1_AF;
            return;
        }
        sr1 |= TWSB_I2C_SR1_ADDR;
        phase = (byte & 1u) ? RX_ADDR : TX_ADDR;
        return;
    }
    if (phase == TX) {
        spend(bus.byte_cycles);
        if (bus.berr > 0) {
            bus.berr--;
            sr1 |= TWSB_I2C_SR1_BERR;
            return;
        }
        if (first_tx_byte) {
            pointer = byte;
            first_tx_byte = 0;
        } else {
            mpu[pointer++ & 0x7Fu] = byte;
        }
        sr1 |= TWSB_I2C_SR1_TXE | TWSB_I2C_SR1_BTF;
        return;
    }
    bus.misuse++;                            /* DR written outside a transmission */
}

static uint32_t read_dr(void)
{
    uint8_t byte = dr;
    if (!(sr1 & TWSB_I2C_SR1_RXNE)) {
        bus.misuse++;                        /* nothing received */
        return byte;
    }
    sr1 &= ~TWSB_I2C_SR1_RXNE;
    if (shift_full) {
        dr = shift;
        shift_full = 0u;
        sr1 = (sr1 & ~TWSB_I2C_SR1_BTF) | TWSB_I2C_SR1_RXNE;
    }
    receive();
    return byte;
}

static uint32_t read_sr2(void)
{
    uint32_t value = msl | (busy() ? TWSB_I2C_SR2_BUSY : 0u) | ((phase == TX_ADDR || phase == TX) ? 4u : 0u);
    if (sr1_read && (sr1 & TWSB_I2C_SR1_ADDR)) {
        sr1 &= ~TWSB_I2C_SR1_ADDR;
        if (phase == TX_ADDR) {
            phase = TX;
            first_tx_byte = 1;
            sr1 |= TWSB_I2C_SR1_TXE;
        } else if (phase == RX_ADDR) {
            phase = RX;
            rx_more = 1;
            receive();
        }
    }
    return value;
}

/* -- the pins: each line is low if driven low as a GPIO output or held by a slave -------- */

static uint32_t pin_mode(int port, int pin) { return (*periph(GPIO_BASE + 0x400u * (uint32_t)port) >> (2 * pin)) & 3u; }
static int pin_out(int port, int pin) { return (*periph(GPIO_BASE + 0x400u * (uint32_t)port + 0x14u) >> pin) & 1u; }

static int scl_line(void)
{
    return !bus.hang && (pin_mode(bus.scl_port, bus.scl_pin) != TWSB_GPIO_MODER_OUTPUT || pin_out(bus.scl_port, bus.scl_pin));
}

static int sda_line(void)
{
    return bus.hold_sda <= 0 && (pin_mode(bus.sda_port, bus.sda_pin) != TWSB_GPIO_MODER_OUTPUT || pin_out(bus.sda_port, bus.sda_pin));
}

static void gpio_write(uint32_t address, uint32_t value)
{
    int scl = scl_line(), sda = sda_line();
    uint32_t offset = (address - GPIO_BASE) % 0x400u;
    if (offset == 0x18u) {                  /* BSRR: set the low half, reset the high half */
        uint32_t *odr = periph(address - 0x18u + 0x14u);
        *odr = (*odr | (value & 0xFFFFu)) & ~(value >> 16);
    } else {
        *periph(address) = value;
    }
    if (!scl && scl_line()) {               /* a clock */
        bus.scl_clocks++;
        if (bus.hold_sda > 0) {
            bus.hold_sda--;                 /* one more bit of the slave's byte clocked out */
        }
    }
    if (scl && scl_line() && sda != sda_line()) {
        if (sda) {
            bus.line_starts++;              /* SDA falls while SCL is high */
        } else {
            bus.line_stops++;               /* SDA rises while SCL is high */
        }
    }
}

/* -- the hooks ---------------------------------------------------------------------------- */

static void tick(void)
{
    spend(bus.access_cycles);
    if (stop_countdown > 0) {
        stop_countdown--;
        if (stop_countdown == 3) {
            stop_now();
        } else if (stop_countdown == 0) {
            cr1 &= ~TWSB_I2C_CR1_STOP;
        }
    }
    *periph(I2C_BASE) = cr1;                /* what a test reads back */
    *periph(I2C_BASE + 0x14u) = sr1;
}

uint32_t twsb_fake_read(const volatile uint32_t *reg)
{
    uintptr_t p = (uintptr_t)reg;
    uint32_t address;
    tick();
    if (p >= (uintptr_t)twsb_fake_core && p < (uintptr_t)twsb_fake_core + sizeof twsb_fake_core) {
        return *reg;                        /* the cycle counter */
    }
    address = 0x40000000u + (uint32_t)(p - (uintptr_t)twsb_fake_periph);
    if (address >= I2C_BASE && address < I2C_BASE + 0x24u) {
        uint32_t offset = address - I2C_BASE, value;
        if (offset == 0x14u) {
            sr1_read = 1;
            return sr1;
        }
        sr1_read = offset == 0x18u ? sr1_read : 0;
        if (offset == 0x00u) {
            return cr1;
        }
        if (offset == 0x10u) {
            return read_dr();
        }
        if (offset == 0x18u) {
            value = read_sr2();
            sr1_read = 0;
            return value;
        }
        return *reg;
    }
    if (address >= GPIO_BASE && address < GPIO_BASE + 0x2000u && (address - GPIO_BASE) % 0x400u == 0x10u) {
        uint32_t port = (address - GPIO_BASE) / 0x400u, idr = *reg;   /* IDR: the lines */
        if ((int)port == bus.scl_port) {
            idr = (idr & ~(1u << bus.scl_pin)) | ((uint32_t)scl_line() << bus.scl_pin);
        }
        if ((int)port == bus.sda_port) {
            idr = (idr & ~(1u << bus.sda_pin)) | ((uint32_t)sda_line() << bus.sda_pin);
        }
        return idr;
    }
    return *reg;
}

void twsb_fake_write(volatile uint32_t *reg, uint32_t value)
{
    uintptr_t p = (uintptr_t)reg;
    uint32_t address = 0x40000000u + (uint32_t)(p - (uintptr_t)twsb_fake_periph);
    tick();
    if (address >= I2C_BASE && address < I2C_BASE + 0x24u) {
        uint32_t offset = address - I2C_BASE;
        if (offset == 0x00u) {
            write_cr1(value);
        } else if (offset == 0x10u) {
            write_dr(value);
        } else if (offset == 0x14u) {
            sr1 = (sr1 & 0x00FFu) | (sr1 & value & 0xFF00u);   /* rc_w0: 0 clears */
        } else {
            *reg = value;
        }
        sr1_read = 0;
        *periph(I2C_BASE) = cr1;
        *periph(I2C_BASE + 0x14u) = sr1;
        return;
    }
    if (address >= GPIO_BASE && address < GPIO_BASE + 0x2000u) {
        gpio_write(address, value);
        return;
    }
    *reg = value;
}

/* -- the interrupts (imu.read = "interrupt") ----------------------------------------------- */

extern void I2C1_EV_IRQHandler(void) __attribute__((weak));
extern void I2C1_ER_IRQHandler(void) __attribute__((weak));

/* The NVIC's part: while CR2 enables an I2C1 error or event that SR1 shows, its handler is
 * called (an error first); with nothing pending the CPU idles for a register access's time.
 * Returns the handlers called; stops after max_idle idle accesses in a row. */
int fake_interrupts(int max_idle)
{
    int calls = 0, idle = 0;
    while (idle < max_idle) {
        uint32_t cr2 = *periph(I2C_BASE + 0x04u);
        uint32_t events = TWSB_I2C_SR1_SB | TWSB_I2C_SR1_ADDR | TWSB_I2C_SR1_BTF;
        uint32_t buffer = TWSB_I2C_SR1_RXNE | TWSB_I2C_SR1_TXE;
        uint32_t errors = TWSB_I2C_SR1_BERR | TWSB_I2C_SR1_ARLO | TWSB_I2C_SR1_AF;
        if ((cr2 & TWSB_I2C_CR2_ITERREN) && (sr1 & errors) && I2C1_ER_IRQHandler) {
            I2C1_ER_IRQHandler();
        } else if ((cr2 & TWSB_I2C_CR2_ITEVTEN)
                   && ((sr1 & events) || ((cr2 & TWSB_I2C_CR2_ITBUFEN) && (sr1 & buffer)))
                   && I2C1_EV_IRQHandler) {
            I2C1_EV_IRQHandler();
        } else {
            tick();
            idle++;
            continue;
        }
        calls++;
        idle = 0;
    }
    return calls;
}
