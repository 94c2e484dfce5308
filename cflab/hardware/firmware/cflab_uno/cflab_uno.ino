// cflab UNO firmware: stage stepper, insertion motor (H-bridge PWM + direction), heartbeat
// stepper, motor watchdog, and the checksummed line protocol described in ../PROTOCOL.md.
//
// Everything is non-blocking: loop() reads serial bytes, advances the stage move (one STEP
// pulse per period, timed with micros()), the settle delay, the heartbeat oscillation and the
// watchdog. A MOVE is acknowledged only after its last pulse and the settle delay.
#include <Arduino.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "cflab_protocol.h"

// ---------------------------------------------------------------- pins (UNO, see PROTOCOL.md)
static const uint8_t PIN_STAGE_STEP = 2;  // PD2
static const uint8_t PIN_STAGE_DIR = 3;   // PD3, HIGH = positive steps
static const uint8_t PIN_MOTOR_DIR = 4;   // PD4, DFRobot 2x2A shield M1 direction, HIGH = insert
static const uint8_t PIN_MOTOR_PWM = 5;   // PD5 / OC0B, DFRobot shield E1 (analogWrite)
static const uint8_t PIN_HB_STEP = 8;     // PB0
static const uint8_t PIN_HB_DIR = 9;      // PB1, HIGH = positive steps
static const uint8_t STEP_PULSE_US = 5;   // STEP high time
static const uint8_t DIR_SETUP_US = 5;    // DIR change to next STEP edge

// ---------------------------------------------------------------- configuration (CFG)
static long cfgMinSteps = DEFAULT_MIN_STEPS;
static long cfgMaxSteps = DEFAULT_MAX_STEPS;
static long cfgStepRateHz = DEFAULT_STEP_RATE_HZ;
static long cfgSettleMs = DEFAULT_SETTLE_MS;
static long cfgWatchdogMs = DEFAULT_WATCHDOG_MS;

// ---------------------------------------------------------------- stage state
enum StageState : uint8_t { STAGE_IDLE, STAGE_STEPPING, STAGE_SETTLING };
static StageState stageState = STAGE_IDLE;
static long stagePos = 0;
static long moveRemaining = 0;
static int8_t moveDir = 1;
static uint32_t lastStepUs = 0;
static uint32_t stepIntervalUs = 1250;
static uint32_t settleStartMs = 0;
static uint16_t moveSeq = 0;
static uint8_t moveCrc = 0;  // identity of the pending MOVE request, for retries
static uint8_t moveLen = 0;

// ---------------------------------------------------------------- motor + watchdog
static int16_t motorPwm = 0;
// Time of the last valid line, micros(): millis() advances in 1.024 ms steps (sometimes two at
// once), which would let the watchdog fire up to about 1 ms before cfgWatchdogMs.
static uint32_t lastValidUs = 0;
static bool watchdogTripped = false;
// Set at every reset (power-on defaults in force, position counter 0), cleared by a valid CFG:
// PING's flag bit 3 tells a host that configured the board that it has since been reset.
static bool unconfigured = true;

// ---------------------------------------------------------------- heartbeat
static bool hbOn = false;
static long hbAmpSteps = 0;
static long hbRateMilliHz = 0;
static long hbPos = 0;
static int8_t hbDir = 1;
static float hbPhase = 0.0f;
static uint32_t hbLastUs = 0;
static uint32_t hbLastStepUs = 0;
static const uint32_t HB_MIN_STEP_INTERVAL_US = 200;

// ---------------------------------------------------------------- line input + reply cache
static char lineBuf[CFLAB_LINE_MAX + 1];
static uint8_t lineLen = 0;
static bool lineOverflow = false;

static bool haveLast = false;        // a sequence number has been executed
static uint16_t lastSeq = 0;
static uint8_t lastCrc = 0;          // CRC of that request's payload
static uint8_t lastLen = 0;          // and its length: identity of the request
static bool lastReplyValid = false;  // false while that request (a MOVE) is still pending
static char lastReply[CFLAB_REPLY_MAX];

static char replyBuf[CFLAB_REPLY_MAX];

// CRC-8, polynomial 0x07, initial value 0, no reflection, no final XOR (CRC-8/SMBUS).
static uint8_t crc8(const char *s, uint8_t n) {
  uint8_t crc = 0;
  for (uint8_t i = 0; i < n; i++) {
    crc ^= (uint8_t)s[i];
    for (uint8_t b = 0; b < 8; b++) crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x07) : (uint8_t)(crc << 1);
  }
  return crc;
}

static int8_t hexVal(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

// Canonical decimal integer: "0" or "-"?[1-9][0-9]{0,6}. Returns false on anything else.
static bool parseInt(const char *s, long *out) {
  bool neg = false;
  if (*s == '-') { neg = true; s++; }
  if (*s < '0' || *s > '9') return false;
  if (*s == '0' && (s[1] != '\0' || neg)) return false;
  long v = 0;
  uint8_t nd = 0;
  for (; *s; s++) {
    if (*s < '0' || *s > '9') return false;
    if (++nd > 7) return false;
    v = v * 10 + (*s - '0');
  }
  *out = neg ? -v : v;
  return true;
}

// Best-effort sequence number of an unverified line: its leading token if it is one.
static uint16_t guessSeq(const char *s, uint8_t n) {
  long v = 0;
  uint8_t i = 0;
  for (; i < n && i < 6 && s[i] >= '0' && s[i] <= '9'; i++) v = v * 10 + (s[i] - '0');
  if (i == 0 || i >= n || s[i] != ' ' || s[0] == '0' || v > SEQ_MAX) return 0;
  return (uint16_t)v;
}

// ---------------------------------------------------------------- replies
static uint8_t replyLen = 0;
static void rStart(uint16_t seq) {
  ultoa((unsigned long)seq, replyBuf, 10);
  replyLen = strlen(replyBuf);
}
static void rWord(const char *w) {
  uint8_t n = strlen(w);
  if (replyLen + 1 + n >= CFLAB_REPLY_MAX - 5) return;
  replyBuf[replyLen++] = ' ';
  memcpy(replyBuf + replyLen, w, n);
  replyLen += n;
  replyBuf[replyLen] = '\0';
}
static void rLong(long v) {
  char t[12];
  ltoa(v, t, 10);
  rWord(t);
}
// Append " *HH\n", send, and optionally cache as the reply to the current sequence number.
static void rSend(bool cache) {
  static const char HEX_DIGITS[] = "0123456789ABCDEF";
  uint8_t crc = crc8(replyBuf, replyLen);
  replyBuf[replyLen++] = ' ';
  replyBuf[replyLen++] = '*';
  replyBuf[replyLen++] = HEX_DIGITS[crc >> 4];
  replyBuf[replyLen++] = HEX_DIGITS[crc & 15];
  replyBuf[replyLen++] = '\n';
  replyBuf[replyLen] = '\0';
  Serial.write((const uint8_t *)replyBuf, replyLen);
  if (cache) {
    memcpy(lastReply, replyBuf, replyLen + 1);
    lastReplyValid = true;
  }
}

static const char *errName(uint8_t code) {
  switch (code) {
    case ERR_CRC: return "CRC";
    case ERR_SYNTAX: return "SYNTAX";
    case ERR_UNKNOWN: return "UNKNOWN";
    case ERR_RANGE: return "RANGE";
    case ERR_OVERFLOW: return "OVERFLOW";
    case ERR_LIMIT: return "LIMIT";
    case ERR_BUSY: return "BUSY";
    case ERR_SEQ: return "SEQ";
  }
  return "?";
}

static void sendError(uint16_t seq, uint8_t code, bool cache) {
  rStart(seq);
  rWord("ERR");
  rLong(code);
  rWord(errName(code));
  rSend(cache);
}

// ---------------------------------------------------------------- actuators
static void setMotor(int16_t pwm) {
  if (pwm != 0 && (pwm < 0) != (motorPwm < 0)) analogWrite(PIN_MOTOR_PWM, 0);  // no shoot-through on reversal
  digitalWrite(PIN_MOTOR_DIR, pwm < 0 ? LOW : HIGH);
  analogWrite(PIN_MOTOR_PWM, pwm < 0 ? -pwm : pwm);
  motorPwm = pwm;
}

static void pulse(uint8_t pin) {
  digitalWrite(pin, HIGH);
  delayMicroseconds(STEP_PULSE_US);
  digitalWrite(pin, LOW);
}

static void sendStatusFields() {
  rLong(stagePos);
  rLong(motorPwm);
  rLong((stageState != STAGE_IDLE ? 1 : 0) | (hbOn ? 2 : 0) | (watchdogTripped ? 4 : 0) |
        (unconfigured ? 8 : 0));
}

// ---------------------------------------------------------------- command execution
// tok[0] is the sequence number, tok[1] the command word, tok[2..] its arguments.
static void execute(uint16_t seq, char **tok, uint8_t ntok) {
  const char *cmd = tok[1];
  uint8_t nargs = ntok - 2;
  long a[5];
  uint8_t want;
  if (!strcmp(cmd, "HELLO") || !strcmp(cmd, "STOP") || !strcmp(cmd, "HBSTOP") ||
      !strcmp(cmd, "PING") || !strcmp(cmd, "ZERO")) want = 0;
  else if (!strcmp(cmd, "MOVE") || !strcmp(cmd, "PWM")) want = 1;
  else if (!strcmp(cmd, "HB")) want = 2;
  else if (!strcmp(cmd, "CFG")) want = 5;
  else { sendError(seq, ERR_UNKNOWN, true); return; }
  if (nargs != want) { sendError(seq, ERR_SYNTAX, true); return; }
  for (uint8_t i = 0; i < nargs; i++) {
    if (!parseInt(tok[2 + i], &a[i])) { sendError(seq, ERR_SYNTAX, true); return; }
  }

  if (!strcmp(cmd, "HELLO")) {
    lastValidUs = micros();
    rStart(seq);
    rWord("OK");
    rWord("CFLAB");
    rLong(CFLAB_PROTOCOL_VERSION);
    rLong(stagePos);
    rLong(cfgMinSteps);
    rLong(cfgMaxSteps);
    rLong(cfgStepRateHz);
    rLong(cfgSettleMs);
    rLong(cfgWatchdogMs);
    rSend(true);
  } else if (!strcmp(cmd, "CFG")) {
    if (a[0] < -LIMIT_ABS_MAX || a[0] > 0 || a[1] < 0 || a[1] > LIMIT_ABS_MAX || a[0] >= a[1] ||
        a[2] < STEP_RATE_MIN_HZ || a[2] > STEP_RATE_MAX_HZ || a[3] < 0 || a[3] > SETTLE_MAX_MS ||
        a[4] < WATCHDOG_MIN_MS || a[4] > WATCHDOG_MAX_MS || stagePos < a[0] || stagePos > a[1]) {
      sendError(seq, ERR_RANGE, true);
      return;
    }
    if (stageState != STAGE_IDLE) { sendError(seq, ERR_BUSY, true); return; }
    cfgMinSteps = a[0];
    cfgMaxSteps = a[1];
    cfgStepRateHz = a[2];
    cfgSettleMs = a[3];
    cfgWatchdogMs = a[4];
    unconfigured = false;
    lastValidUs = micros();
    rStart(seq);
    rWord("OK");
    rSend(true);
  } else if (!strcmp(cmd, "MOVE")) {
    if (a[0] < -LIMIT_ABS_MAX || a[0] > LIMIT_ABS_MAX) { sendError(seq, ERR_RANGE, true); return; }
    if (stageState != STAGE_IDLE) { sendError(seq, ERR_BUSY, true); return; }
    long target = stagePos + a[0];
    if (target < cfgMinSteps || target > cfgMaxSteps) { sendError(seq, ERR_LIMIT, true); return; }
    lastValidUs = micros();
    moveSeq = seq;
    moveCrc = lastCrc;
    moveLen = lastLen;
    lastReplyValid = false;  // the reply comes when the move has settled
    moveRemaining = a[0] < 0 ? -a[0] : a[0];
    moveDir = a[0] < 0 ? -1 : 1;
    digitalWrite(PIN_STAGE_DIR, moveDir > 0 ? HIGH : LOW);
    stepIntervalUs = 1000000UL / (uint32_t)cfgStepRateHz;
    lastStepUs = micros();
    if (moveRemaining == 0) {
      stageState = STAGE_SETTLING;
      settleStartMs = millis();
    } else {
      stageState = STAGE_STEPPING;
    }
  } else if (!strcmp(cmd, "PWM")) {
    if (a[0] < -PWM_MAX || a[0] > PWM_MAX) { sendError(seq, ERR_RANGE, true); return; }
    setMotor((int16_t)a[0]);
    watchdogTripped = false;
    lastValidUs = micros();
    rStart(seq);
    rWord("OK");
    rLong(motorPwm);
    rSend(true);
  } else if (!strcmp(cmd, "STOP")) {
    setMotor(0);
    lastValidUs = micros();
    rStart(seq);
    rWord("OK");
    rLong(0);
    rSend(true);
  } else if (!strcmp(cmd, "HB")) {
    // 2*pi*A*f <= HB_PEAK_RATE_MAX_HZ  <=>  A * f_mHz * 6283 <= HB_PEAK_RATE_MAX_HZ * 1e6
    if (a[0] < 1 || a[0] > HB_AMP_MAX_STEPS || a[1] < 1 || a[1] > HB_RATE_MAX_MHZ ||
        (float)a[0] * (float)a[1] * 6.2831853f > (float)HB_PEAK_RATE_MAX_HZ * 1000.0f) {
      sendError(seq, ERR_RANGE, true);
      return;
    }
    if (!hbOn || hbAmpSteps != a[0] || hbRateMilliHz != a[1]) {
      if (!hbOn) { hbPhase = 0.0f; hbLastUs = micros(); }
      hbAmpSteps = a[0];
      hbRateMilliHz = a[1];
      hbOn = true;
    }
    lastValidUs = micros();
    rStart(seq);
    rWord("OK");
    rSend(true);
  } else if (!strcmp(cmd, "HBSTOP")) {
    hbOn = false;  // the loop steps back to the rest position (0)
    lastValidUs = micros();
    rStart(seq);
    rWord("OK");
    rSend(true);
  } else if (!strcmp(cmd, "PING")) {
    lastValidUs = micros();
    rStart(seq);
    rWord("OK");
    sendStatusFields();
    rSend(true);
  } else if (!strcmp(cmd, "ZERO")) {
    if (stageState != STAGE_IDLE) { sendError(seq, ERR_BUSY, true); return; }
    stagePos = 0;
    lastValidUs = micros();
    rStart(seq);
    rWord("OK");
    rLong(0);
    rSend(true);
  }
}

// A complete line (without its '\n'): check framing and checksum, then sequence, then execute.
static void handleLine(char *s, uint8_t n) {
  if (n > 0 && s[n - 1] == '\r') n--;
  if (n == 0) return;  // blank lines are ignored
  uint16_t gseq = guessSeq(s, n);
  if (n < 4 || s[n - 4] != ' ' || s[n - 3] != '*' || hexVal(s[n - 2]) < 0 || hexVal(s[n - 1]) < 0) {
    sendError(gseq, ERR_SYNTAX, false);
    return;
  }
  uint8_t plen = n - 4;
  uint8_t crc = crc8(s, plen);
  if (crc != (uint8_t)(hexVal(s[n - 2]) * 16 + hexVal(s[n - 1]))) {
    sendError(gseq, ERR_CRC, false);
    return;
  }
  if (memchr(s, '\0', plen) != NULL) {  // a NUL would hide the rest of the line from strcmp
    sendError(gseq, ERR_SYNTAX, false);
    return;
  }
  s[plen] = '\0';
  // Tokens: single spaces between non-empty printable-ASCII words.
  char *tok[CFLAB_MAX_TOKENS];
  uint8_t ntok = 0;
  char *p = s;
  bool ok = plen > 0;
  while (ok && *p) {
    if (ntok == CFLAB_MAX_TOKENS) { ok = false; break; }
    tok[ntok++] = p;
    while (*p && *p != ' ') {
      if (*p < 0x21 || *p > 0x7E) ok = false;
      p++;
    }
    if (*p == ' ') {
      *p++ = '\0';
      if (*p == '\0' || *p == ' ') ok = false;  // trailing or double space
    }
  }
  long seqv = 0;
  if (!ok || ntok < 2 || !parseInt(tok[0], &seqv) || seqv < 1 || seqv > SEQ_MAX) {
    sendError(gseq, ERR_SYNTAX, false);
    return;
  }
  uint16_t seq = (uint16_t)seqv;
  bool isHello = !strcmp(tok[1], "HELLO");
  if (stageState != STAGE_IDLE && seq == moveSeq && crc == moveCrc && plen == moveLen) {
    lastValidUs = micros();  // a retry of the running MOVE: its one reply comes when it settles
    return;
  }
  if (haveLast && seq == lastSeq && !isHello) {
    if (crc == lastCrc && plen == lastLen) {
      lastValidUs = micros();  // a retry: the host is alive
      if (lastReplyValid) Serial.write((const uint8_t *)lastReply, strlen(lastReply));
      // else: that MOVE is still running; its reply is sent when it has settled
    } else {
      sendError(seq, ERR_SEQ, false);
    }
    return;
  }
  haveLast = true;
  lastSeq = seq;
  lastCrc = crc;
  lastLen = plen;
  lastReplyValid = false;
  execute(seq, tok, ntok);
}

static void pollSerial() {
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\n') {
      if (lineOverflow) {
        sendError(guessSeq(lineBuf, lineLen), ERR_OVERFLOW, false);
      } else {
        handleLine(lineBuf, lineLen);
      }
      lineLen = 0;
      lineOverflow = false;
    } else if (lineLen < CFLAB_LINE_MAX) {
      lineBuf[lineLen++] = c;
    } else {
      lineOverflow = true;  // keep the prefix (for the sequence guess), drop the rest
    }
  }
}

// ---------------------------------------------------------------- periodic tasks
static void serviceStage() {
  if (stageState == STAGE_STEPPING) {
    uint32_t now = micros();
    if ((uint32_t)(now - lastStepUs) >= stepIntervalUs) {
      lastStepUs = now;
      pulse(PIN_STAGE_STEP);
      stagePos += moveDir;
      if (--moveRemaining == 0) {
        stageState = STAGE_SETTLING;
        settleStartMs = millis();
      }
    }
  } else if (stageState == STAGE_SETTLING) {
    if ((uint32_t)(millis() - settleStartMs) >= (uint32_t)cfgSettleMs) {
      stageState = STAGE_IDLE;
      rStart(moveSeq);
      rWord("OK");
      rLong(stagePos);
      bool current = haveLast && lastSeq == moveSeq;
      rSend(current);  // cache only if no later request has replaced it
    }
  }
}

static void serviceHeartbeat() {
  uint32_t now = micros();
  long target = 0;
  if (hbOn) {
    float dt = (float)(uint32_t)(now - hbLastUs) * 1e-6f;
    hbLastUs = now;
    hbPhase += 6.2831853f * ((float)hbRateMilliHz * 1e-3f) * dt;
    while (hbPhase >= 6.2831853f) hbPhase -= 6.2831853f;
    target = lround((float)hbAmpSteps * sinf(hbPhase));
  }
  if (target == hbPos) return;
  if ((uint32_t)(now - hbLastStepUs) < HB_MIN_STEP_INTERVAL_US) return;
  int8_t dir = target > hbPos ? 1 : -1;
  if (dir != hbDir) {
    hbDir = dir;
    digitalWrite(PIN_HB_DIR, dir > 0 ? HIGH : LOW);
    delayMicroseconds(DIR_SETUP_US);
  }
  hbLastStepUs = now;
  pulse(PIN_HB_STEP);
  hbPos += dir;
}

static void serviceWatchdog() {
  if (motorPwm != 0 && (uint32_t)(micros() - lastValidUs) >= (uint32_t)cfgWatchdogMs * 1000UL) {
    setMotor(0);
    watchdogTripped = true;
  }
}

void setup() {
  pinMode(PIN_STAGE_STEP, OUTPUT);
  pinMode(PIN_STAGE_DIR, OUTPUT);
  pinMode(PIN_MOTOR_DIR, OUTPUT);
  pinMode(PIN_MOTOR_PWM, OUTPUT);
  pinMode(PIN_HB_STEP, OUTPUT);
  pinMode(PIN_HB_DIR, OUTPUT);
  digitalWrite(PIN_STAGE_STEP, LOW);
  digitalWrite(PIN_HB_STEP, LOW);
  digitalWrite(PIN_HB_DIR, HIGH);
  hbDir = 1;
  setMotor(0);
  Serial.begin(115200);
  lastValidUs = micros();
}

void loop() {
  pollSerial();
  serviceStage();
  serviceHeartbeat();
  serviceWatchdog();
}
