"""The ATmega328P as the Arduino Uno and Nano wire it: pins, timer outputs, interrupts, clocks.

Facts of Microchip DS40002061 (ATmega48A/PA/88A/PA/168A/PA/328/P), sec. 1 "Pin Configurations"
(the 28-pin DIP of the Uno, the 32-pin TQFP of the Nano with its analog-only ADC6/ADC7) and
sec. 14.3 "Alternate Port Functions" (tables 14-3, 14-6, 14-9), and of the Arduino boards'
pin numbering (D0-D13 on ports D and B, A0-A5 on port C). Register and bit names are
avr-libc's (<avr/iom328p.h>); tests/test_arduino_board.py checks every one the templates use
against that header.

Timer choices (docs/board.md, "Arduino Uno and Nano"): Timer1 makes the control period (CTC on
OCR1A), so its outputs OC1A (D9) and OC1B (D10) are refused for PWM; Timer0 runs the Arduino
core's millis(), micros() and delay() (its overflow interrupt, fast PWM at F_CPU / 64 / 256),
so its outputs OC0B (D5) and OC0A (D6) are refused too, in both builds, so that the sketch and
the bare build of one board file drive the same pins; the motors' PWM is Timer2's OC2B (D3)
and OC2A (D11).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Pin", "PINS", "NANO_ONLY", "PWM_OUTPUTS", "REFUSED_PWM", "INT_PINS", "PCINT_GROUPS",
           "TWI_SDA", "TWI_SCL", "UART_RX", "UART_TX", "F_CPU_HZ", "TIMER1_PRESCALERS",
           "timer1_ctc", "timer2_pwm", "TIMER2_PWM", "twi_bit_rate", "uart_divisor",
           "WDT_TIMEOUTS_MS", "MCU", "SRAM_BYTES", "FLASH_BYTES", "BOOTLOADER_BYTES", "FQBN"]

MCU = "atmega328p"            # avr-gcc -mmcu, avrdude -p m328p
F_CPU_HZ = 16_000_000         # the Uno's and Nano's crystal (resonator on the Uno)
FLASH_BYTES = 32 * 1024
# The bootloader at the top of the flash: the Uno's optiboot (512 B: the IDE's 32,256-byte
# sketch limit); a Nano may still have the old ATmegaBOOT (2,048 B), so its limit is that one's.
BOOTLOADER_BYTES = {"arduino-uno": 512, "arduino-nano": 2048}
SRAM_BYTES = 2 * 1024
# arduino-builder's board names (arduino-core-avr's boards.txt): the Nano with the old
# ATmegaBOOT, as BOOTLOADER_BYTES assumes
FQBN = {"arduino-uno": "arduino:avr:uno", "arduino-nano": "arduino:avr:nano:cpu=atmega328old"}


@dataclass(frozen=True)
class Pin:
    """An Arduino pin: its port letter and bit, its pin-change interrupt number (PCINTn),
    None for the Nano's analog-only A6/A7, which have no digital port at all."""
    name: str
    port: str | None
    bit: int | None
    pcint: int | None

    @property
    def digital(self):
        return self.port is not None


def _pins():
    out = {}
    for n in range(8):                                  # D0-D7: PD0-PD7, PCINT16-23
        out[f"D{n}"] = Pin(f"D{n}", "D", n, 16 + n)
    for n in range(8, 14):                              # D8-D13: PB0-PB5, PCINT0-5
        out[f"D{n}"] = Pin(f"D{n}", "B", n - 8, n - 8)
    for n in range(6):                                  # A0-A5: PC0-PC5, PCINT8-13
        out[f"A{n}"] = Pin(f"A{n}", "C", n, 8 + n)
    return out


PINS = _pins()                                          # the Uno's
NANO_ONLY = {"A6": Pin("A6", None, None, None),         # ADC6, ADC7: TQFP only, input to the
             "A7": Pin("A7", None, None, None)}         # ADC multiplexer and nothing else

# Timer outputs: pin -> (timer, output compare unit); table 14-6 (OC1A/OC1B/OC2A on PB1-PB3)
# and 14-9 (OC2B PD3, OC0B PD5, OC0A PD6).
PWM_OUTPUTS = {"D3": (2, "B"), "D5": (0, "B"), "D6": (0, "A"), "D9": (1, "A"), "D10": (1, "B"),
               "D11": (2, "A")}
REFUSED_PWM = {
    0: "Timer0 runs the Arduino core's millis(), micros() and delay(): its outputs D5 (OC0B) "
       "and D6 (OC0A) are not used for the motors (use D3 and D11, Timer2's)",
    1: "Timer1 makes the control period (CTC): its outputs D9 (OC1A) and D10 (OC1B) cannot "
       "carry PWM (use D3 and D11, Timer2's)",
}
INT_PINS = {"D2": 0, "D3": 1}                           # INT0 PD2, INT1 PD3
# PCINT group (PCICR bit PCIEn, mask PCMSKn, vector PCINTn_vect) of each port
PCINT_GROUPS = {"B": 0, "C": 1, "D": 2}
TWI_SDA, TWI_SCL = "A4", "A5"                           # PC4 SDA, PC5 SCL: fixed on the chip
UART_RX, UART_TX = "D0", "D1"                           # PD0 RXD, PD1 TXD (the USB serial)
LED_PIN = "D13"                                         # PB5 SCK, the Uno's "L" LED

TIMER1_PRESCALERS = {1: 1, 8: 2, 64: 3, 256: 4, 1024: 5}    # N -> CS12:0 (table 15-6)


def timer1_ctc(period_s):
    """(prescaler, CS1 bits, OCR1A) making ``period_s`` exactly in CTC mode at F_CPU_HZ with the
    smallest prescaler (the finest count), or None: the period is F_CPU * period cycles, a
    whole number, divided by N into at most 65536 counts (OCR1A = counts - 1)."""
    cycles = F_CPU_HZ * period_s
    whole = round(cycles)
    if whole < 1 or abs(cycles - whole) > 1e-6 * max(1.0, cycles):
        return None
    for n, cs in TIMER1_PRESCALERS.items():
        if whole % n == 0 and whole // n <= 65536:
            return n, cs, whole // n - 1
    return None


# Timer2 PWM at F_CPU_HZ: (mode, prescaler) -> Hz; fast PWM counts 256 per period, phase
# correct 510 (DS40002061 eq. in 18.7.3 and 18.7.4). CS22:0 of each prescaler (table 18-9).
TIMER2_CS = {1: 1, 8: 2, 32: 3, 64: 4, 128: 5, 256: 6, 1024: 7}
TIMER2_PWM = {}
for _n in (1, 8, 32):
    TIMER2_PWM[F_CPU_HZ / (_n * 256)] = ("fast", _n)
    TIMER2_PWM[F_CPU_HZ / (_n * 510)] = ("phase_correct", _n)


def timer2_pwm(hz):
    """(mode, prescaler, CS2 bits, Hz made) of the Timer2 PWM within 0.5 % of ``hz`` (31372.5
    Hz may be written 31372 or 31250), or None."""
    for f, (mode, n) in TIMER2_PWM.items():
        if abs(hz - f) <= 0.005 * f:
            return mode, n, TIMER2_CS[n], f
    return None


def twi_bit_rate(hz):
    """TWBR with prescaler 1 for SCL ``hz`` (SCL = F_CPU / (16 + 2 TWBR), DS40002061 22.5.2),
    or None when it is not a whole number in 10..255 (TWBR >= 10 for a master, older data
    sheets' note; 400 kHz is 12, 100 kHz 72)."""
    twbr2 = F_CPU_HZ / hz - 16
    if abs(twbr2 - round(twbr2)) > 1e-9 or round(twbr2) % 2:
        return None
    twbr = round(twbr2) // 2
    return twbr if 10 <= twbr <= 255 else None


def uart_divisor(baud):
    """(UBRR0, U2X0, relative error) for ``baud``: double speed (8 samples a bit), as the
    Arduino core chooses, except where normal speed is closer (DS40002061 table 20-1)."""
    best = None
    for u2x, div in ((1, 8), (0, 16)):
        ubrr = max(0, min(4095, round(F_CPU_HZ / (div * baud)) - 1))
        err = F_CPU_HZ / (div * (ubrr + 1)) / baud - 1
        if best is None or abs(err) < abs(best[2]) - 1e-12:
            best = (ubrr, u2x, err)
    return best


# The watchdog's timeouts (WDP3:0 = 0..9, 2K..1024K cycles of the 128 kHz oscillator:
# 16 ms .. 8 s, DS40002061 table 11-2), ms as typical.
WDT_TIMEOUTS_MS = {0: 16, 1: 32, 2: 64, 3: 125, 4: 250, 5: 500, 6: 1000, 7: 2000, 8: 4000,
                   9: 8000}
