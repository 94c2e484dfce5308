// cflab UNO firmware: protocol constants shared by the sketch (see ../PROTOCOL.md).
// The host side mirrors every value here in cflab/hardware/uno_protocol.py; change both together.
#ifndef CFLAB_PROTOCOL_H
#define CFLAB_PROTOCOL_H

#include <stdint.h>

#define CFLAB_PROTOCOL_VERSION 1

// A request line holds at most this many bytes before its '\n' (the '\r' of "\r\n" counts).
#define CFLAB_LINE_MAX 63
#define CFLAB_MAX_TOKENS 8
#define CFLAB_REPLY_MAX 72

// Error codes carried by "<seq> ERR <code> <name> *<crc>" replies.
#define ERR_CRC 1       // checksum mismatch
#define ERR_SYNTAX 2    // malformed line (framing, tokens, numbers, argument count)
#define ERR_UNKNOWN 3   // unknown command word
#define ERR_RANGE 4     // argument outside its range
#define ERR_OVERFLOW 5  // line longer than CFLAB_LINE_MAX
#define ERR_LIMIT 6     // stage move would leave the travel limits (nothing moved)
#define ERR_BUSY 7      // stage is moving
#define ERR_SEQ 8       // sequence number re-used with a different line

// Argument ranges.
#define SEQ_MAX 65535L
#define INT_ABS_MAX 9999999L
#define LIMIT_ABS_MAX 1000000L
#define STEP_RATE_MIN_HZ 1L
#define STEP_RATE_MAX_HZ 5000L
#define SETTLE_MAX_MS 10000L
#define WATCHDOG_MIN_MS 50L
#define WATCHDOG_MAX_MS 10000L
#define PWM_MAX 255L
#define HB_AMP_MAX_STEPS 4000L
#define HB_RATE_MAX_MHZ 5000L
#define HB_PEAK_RATE_MAX_HZ 4000L  // 2*pi*amplitude*rate, steps/s

// Defaults until the host sends CFG (StageConfig defaults: 1600 usteps/rev, 8 mm lead).
#define DEFAULT_MIN_STEPS (-1000L)
#define DEFAULT_MAX_STEPS 8000L
#define DEFAULT_STEP_RATE_HZ 800L
#define DEFAULT_SETTLE_MS 50L
#define DEFAULT_WATCHDOG_MS 300L

#endif
