"""The STM32F407's facts the board layer relies on: timers, alternate functions, pins, clock tree.

Register-level facts of RM0090 and the STM32F407 datasheet, in one place: the timers (bus,
counter width, encoder interface, channels), the alternate-function table of the pins the
firmware may use, the peripheral clock-enable bits and interrupt numbers, and the clock solver
(PLL settings, bus dividers and flash wait states for a SYSCLK, RM0090 sec. 6.3 and 3.5). The
description loader checks a board file against them; the template context prints them.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from ...errors import SpecError

__all__ = ["TIMERS", "ENCODER_TIMERS", "CONTROL_TIMERS", "PWM_TIMERS", "ALTERNATE", "I2C_BUSES",
           "UARTS", "PIN", "APB1", "APB2", "IRQ", "I2C_IRQ", "PPRE", "HSI_HZ", "PULLS", "DISCOVERY_LEDS", "Clock",
           "solve_clock"]

# Timers of the STM32F407 (RM0090 sec. 17-20): bus, counter width, encoder interface, channels.
TIMERS = {
    "TIM1": ("APB2", 16, True, 4), "TIM8": ("APB2", 16, True, 4),
    "TIM2": ("APB1", 32, True, 4), "TIM5": ("APB1", 32, True, 4),
    "TIM3": ("APB1", 16, True, 4), "TIM4": ("APB1", 16, True, 4),
    "TIM9": ("APB2", 16, False, 2), "TIM12": ("APB1", 16, False, 2),
    "TIM10": ("APB2", 16, False, 1), "TIM11": ("APB2", 16, False, 1),
    "TIM13": ("APB1", 16, False, 1), "TIM14": ("APB1", 16, False, 1),
    "TIM6": ("APB1", 16, False, 0), "TIM7": ("APB1", 16, False, 0),
}
ENCODER_TIMERS = tuple(t for t, (_, _, enc, _) in TIMERS.items() if enc)
# Timers QEMU's netduinoplus2 models (TIM2-TIM5): the control timer must be one of them for the
# firmware to boot there too; on the real chip any general-purpose timer would do.
CONTROL_TIMERS = ("TIM2", "TIM3", "TIM4", "TIM5")
PWM_TIMERS = ("TIM1", "TIM8", "TIM2", "TIM3", "TIM4", "TIM5")
# Alternate functions (RM0090 / STM32F407 datasheet table 9): signal -> {pin: AF number}.
ALTERNATE = {
    "TIM1_CH1": {"PA8": 1, "PE9": 1}, "TIM1_CH2": {"PA9": 1, "PE11": 1},
    "TIM1_CH3": {"PA10": 1, "PE13": 1}, "TIM1_CH4": {"PA11": 1, "PE14": 1},
    "TIM2_CH1": {"PA0": 1, "PA5": 1, "PA15": 1}, "TIM2_CH2": {"PA1": 1, "PB3": 1},
    "TIM2_CH3": {"PA2": 1, "PB10": 1}, "TIM2_CH4": {"PA3": 1, "PB11": 1},
    "TIM3_CH1": {"PA6": 2, "PB4": 2, "PC6": 2}, "TIM3_CH2": {"PA7": 2, "PB5": 2, "PC7": 2},
    "TIM3_CH3": {"PB0": 2, "PC8": 2}, "TIM3_CH4": {"PB1": 2, "PC9": 2},
    "TIM4_CH1": {"PB6": 2, "PD12": 2}, "TIM4_CH2": {"PB7": 2, "PD13": 2},
    "TIM4_CH3": {"PB8": 2, "PD14": 2}, "TIM4_CH4": {"PB9": 2, "PD15": 2},
    "TIM5_CH1": {"PA0": 2}, "TIM5_CH2": {"PA1": 2}, "TIM5_CH3": {"PA2": 2}, "TIM5_CH4": {"PA3": 2},
    "TIM8_CH1": {"PC6": 3}, "TIM8_CH2": {"PC7": 3}, "TIM8_CH3": {"PC8": 3}, "TIM8_CH4": {"PC9": 3},
    "TIM1_BKIN": {"PA6": 1, "PB12": 1, "PE15": 1}, "TIM8_BKIN": {"PA6": 3, "PI4": 3},
    "I2C1_SCL": {"PB6": 4, "PB8": 4}, "I2C1_SDA": {"PB7": 4, "PB9": 4},
    "I2C2_SCL": {"PB10": 4}, "I2C2_SDA": {"PB11": 4},
    "I2C3_SCL": {"PA8": 4}, "I2C3_SDA": {"PC9": 4},
    "USART1_TX": {"PA9": 7, "PB6": 7}, "USART1_RX": {"PA10": 7, "PB7": 7},
    "USART2_TX": {"PA2": 7, "PD5": 7}, "USART2_RX": {"PA3": 7, "PD6": 7},
    "USART3_TX": {"PB10": 7, "PC10": 7, "PD8": 7}, "USART3_RX": {"PB11": 7, "PC11": 7, "PD9": 7},
}
# GPIOx_PUPDR (RM0090 8.4.4): 2 bits a pin, 00 no pull, 01 pull-up, 10 pull-down; the
# internal resistors are 30-50 kOhm (STM32F407 datasheet, I/O static characteristics).
PULLS = {"none": 0, "up": 1, "down": 2}
# The STM32F4DISCOVERY's user LEDs (UM1472 sec. 6.3; ST's BSP stm32f4_discovery.h): each pin
# drives an LED and its resistor to ground, so an input there sees that load and the LED
# lights with the signal.
DISCOVERY_LEDS = {"PD12": "LD4 green", "PD13": "LD3 orange", "PD14": "LD5 red", "PD15": "LD6 blue"}
I2C_BUSES = ("I2C1", "I2C2", "I2C3")
UARTS = ("USART1", "USART2", "USART3")
PIN = re.compile(r"P([A-I])([0-9]|1[0-5])\Z")
# Clock-enable bits (RCC_APB1ENR, RCC_APB2ENR), control-timer interrupts, APB prescaler codes.
APB1 = {"TIM2": 0, "TIM3": 1, "TIM4": 2, "TIM5": 3, "TIM6": 4, "TIM7": 5, "TIM12": 6,
        "TIM13": 7, "TIM14": 8, "USART2": 17, "USART3": 18, "I2C1": 21, "I2C2": 22, "I2C3": 23,
        "PWR": 28}
APB2 = {"TIM1": 0, "TIM8": 1, "USART1": 4, "TIM9": 16, "TIM10": 17, "TIM11": 18}
IRQ = {"TIM2": 28, "TIM3": 29, "TIM4": 30, "TIM5": 50}
# each bus's event and error interrupts (stm32f407xx.h: I2Cn_EV_IRQn, I2Cn_ER_IRQn)
I2C_IRQ = {"I2C1": (31, 32), "I2C2": (33, 34), "I2C3": (72, 73)}
# The advanced timers' break interrupts (CMSIS stm32f407xx.h: TIM1_BRK_TIM9_IRQn,
# TIM8_BRK_TIM12_IRQn), each a vector shared with a general-purpose timer twsbgen never uses.
BREAK_IRQ = {"TIM1": ("TIM1_BRK_TIM9", 24), "TIM8": ("TIM8_BRK_TIM12", 43)}
PPRE = {1: 0b000, 2: 0b100, 4: 0b101, 8: 0b110, 16: 0b111}

# RM0090 limits: VCO input 1-2 MHz, VCO output 100-432 MHz, SYSCLK <= 168 MHz, HSE 4-26 MHz;
# APB1 <= 42 MHz, APB2 <= 84 MHz; flash wait states at 2.7-3.6 V: one per 30 MHz of HCLK.
HSI_HZ = 16_000_000
MAX_SYSCLK, MAX_APB1, MAX_APB2 = 168_000_000, 42_000_000, 84_000_000


@dataclass(frozen=True)
class Clock:
    """The solved clock tree: SYSCLK = HSE / pllm * plln / pllp; HCLK = SYSCLK (AHB /1)."""
    hse_hz: int
    sysclk_hz: int
    pllm: int
    plln: int
    pllp: int
    pllq: int
    apb1_div: int
    apb2_div: int
    flash_wait_states: int

    @property
    def pclk1_hz(self):
        return self.sysclk_hz // self.apb1_div

    @property
    def pclk2_hz(self):
        return self.sysclk_hz // self.apb2_div

    def timer_clock_hz(self, timer):
        """RM0090 sec. 6.2: a timer on an APB with a divider > 1 runs at twice its PCLK."""
        bus = TIMERS[timer][0]
        div, pclk = (self.apb1_div, self.pclk1_hz) if bus == "APB1" else (self.apb2_div, self.pclk2_hz)
        return pclk if div == 1 else 2 * pclk


def solve_clock(hse_hz, sysclk_hz, path, key="mcu.sysclk_hz") -> Clock:
    """PLL settings that make ``sysclk_hz`` exactly from ``hse_hz``; SpecError if none do.
    Prefers a 2 MHz VCO input (RM0090: it limits PLL jitter), then the lowest VCO."""
    if not 4_000_000 <= hse_hz <= 26_000_000:
        raise SpecError(path, "mcu.hse_hz", f"{hse_hz} Hz: the HSE crystal must be 4-26 MHz")
    if not 24_000_000 <= sysclk_hz <= MAX_SYSCLK:
        raise SpecError(path, key, f"{sysclk_hz} Hz: SYSCLK from the PLL must be 24-168 MHz")
    best = None
    for m in range(2, 64):
        vco_in = hse_hz / m
        if not 1e6 <= vco_in <= 2e6:
            continue
        for p in (2, 4, 6, 8):
            vco = sysclk_hz * p
            if not 100e6 <= vco <= 432e6 or (vco * m) % hse_hz:
                continue
            n = vco * m // hse_hz
            if 50 <= n <= 432:
                rank = (abs(vco_in - 2e6), vco)
                if best is None or rank < best[0]:
                    best = (rank, m, n, p, vco)
    if best is None:
        raise SpecError(path, key, f"the PLL cannot make {sysclk_hz} Hz from a {hse_hz} Hz HSE "
                        "(SYSCLK = HSE / M * N / P with a 1-2 MHz VCO input, 100-432 MHz VCO, "
                        "P in 2, 4, 6, 8)")
    _, m, n, p, vco = best
    q = max(2, min(15, math.ceil(vco / 48e6)))   # USB/SDIO clock <= 48 MHz (unused here)
    apb1 = next(d for d in (1, 2, 4, 8, 16) if sysclk_hz / d <= MAX_APB1)
    apb2 = next(d for d in (1, 2, 4, 8, 16) if sysclk_hz / d <= MAX_APB2)
    wait = math.ceil(sysclk_hz / 30e6) - 1
    return Clock(hse_hz, sysclk_hz, m, n, p, q, apb1, apb2, wait)
