/*
 * Written once by twsbgen emit-c for stm32f4: yours to edit; emit-c never overwrites it.
 */
/*
 * Your code: twsbgen writes this file once and never overwrites it (delete it
 * to get a fresh copy). twsb_user_init runs after the board and control set-up,
 * before the control timer starts; twsb_user_step at the end of every control
 * step, in the control interrupt (keep it short: it counts against the period).
 * Add more sources with EXTRA_SRCS and flags with EXTRA_CFLAGS (see Makefile).
 */
#include "twsb_board.h"

void twsb_user_init(void)
{
}

void twsb_user_step(twsb_app_t *app)
{
    (void)app;
}
