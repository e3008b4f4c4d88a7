#include "protocol.h"

#include <string.h>

#include "cobs.h"
#include "crc16.h"
#include "msgpack_lite.h"

#if defined(__AVR__)
#include <avr/pgmspace.h>
#define OC_PROGMEM PROGMEM
#define OC_BYTE(p) pgm_read_byte(p)
#define OC_DWORD(p) pgm_read_dword(p)
#else
#define OC_PROGMEM
#define OC_BYTE(p) (*(p))
#define OC_DWORD(p) (*(p))
#endif

// Decode robot -> host messages too (host tools and tests). The robot itself only needs the
// host -> robot types: without them the firmware drops the string and sensor-array decoding (and
// UTF-8 validation), about 0.5 KB of flash; a robot -> host frame sent to the robot is then
// reported as an unknown type.
#ifndef ODOCAL_DECODE_ROBOT_MESSAGES
#if defined(__AVR__)
#define ODOCAL_DECODE_ROBOT_MESSAGES 0
#else
#define ODOCAL_DECODE_ROBOT_MESSAGES 1
#endif
#endif

namespace odocal {

namespace {

// Field kinds: integer kinds index the bounds tables; then strings and the sensors array.
enum Kind {
  K_U8 = 0,
  K_U16,
  K_U32,
  K_I32,
  K_0_1,
  K_0_2,
  K_0_5,
  K_0_4,
  K_0_15,
  K_LAPS,
  K_SPEED,
  K_SIZE,
  K_TPERIOD,
  K_VERSION,
  K_CDEG,  // a Move's turns: -18000..18000 centidegrees
  K_DIST,  // a Move's straight: 0..5000 mm
  K_N_INT_KINDS,
  K_ID = K_N_INT_KINDS,  // robot id: 1..8 of [A-Za-z0-9_-]
  K_VTEXT,               // firmware version: <= 12 characters of UTF-8
  K_SENSORS              // 5 readings 0..1000
};

const int32_t kLo[K_N_INT_KINDS] OC_PROGMEM = {
    0, 0, 0, -2147483647L - 1, 0, 0, 0, 0, 0, 1, 10, 100, 0, 0, -18000, 0};
const uint32_t kHi[K_N_INT_KINDS] OC_PROGMEM = {
    255, 65535, 4294967295UL, 2147483647UL, 1, 2, 5, 4, 15, 10, 1000, 5000, 60000,
    2147483647UL, 18000, 5000};

const uint8_t MAX_FIELDS = 10;

struct Schema {
  uint8_t type;
  uint8_t n_fields;    // after seq
  uint8_t n_required;  // the rest have defaults (see field_default)
  uint8_t kinds[MAX_FIELDS];
};

const Schema kSchemas[] OC_PROGMEM = {
    {T_HELLO_REQ, 1, 0, {K_U8}},
    {T_PARAMS_GET, 0, 0, {0}},
    {T_PARAMS_SET, 5, 5, {K_VERSION, K_I32, K_I32, K_I32, K_I32}},
    {T_RUN, 8, 3, {K_U32, K_0_5, K_0_1, K_LAPS, K_SPEED, K_SIZE, K_TPERIOD, K_0_1}},
    {T_STOP, 0, 0, {0}},
    {T_SET_ID, 1, 1, {K_ID}},
    {T_MOVE, 7, 4, {K_U32, K_CDEG, K_DIST, K_CDEG, K_SPEED, K_TPERIOD, K_0_1}},
    {T_HELLO,
     10,
     10,
     {K_U8, K_VTEXT, K_ID, K_0_2, K_0_2, K_VERSION, K_I32, K_I32, K_I32, K_I32}},
    {T_PARAMS, 6, 6, {K_U16, K_VERSION, K_I32, K_I32, K_I32, K_I32}},
    {T_ACCEPT, 2, 2, {K_U16, K_U32}},
    {T_REJECT, 2, 2, {K_U16, K_U8}},
    {T_TELEMETRY, 7, 7, {K_U32, K_I32, K_I32, K_I32, K_I32, K_I32, K_SENSORS}},
    {T_EVENT, 6, 5, {K_U32, K_0_5, K_U32, K_I32, K_I32, K_I32}},
    {T_SEGMENT, 6, 6, {K_U32, K_U8, K_0_1, K_I32, K_I32, K_U32}},
    {T_RESULT, 8, 7, {K_U32, K_0_5, K_0_1, K_U8, K_I32, K_I32, K_I32, K_I32}},
    {T_ERROR, 2, 2, {K_U16, K_U8}},
    {T_ACK, 1, 1, {K_U16}},
    {T_CROSSING, 6, 6, {K_U32, K_0_1, K_0_15, K_0_4, K_I32, K_I32}},
};
const uint8_t N_SCHEMAS = sizeof(kSchemas) / sizeof(kSchemas[0]);

// Default of an optional (trailing) integer field, by field position after seq.
int32_t field_default(uint8_t type, uint8_t field) {
  switch (type) {
    case T_HELLO_REQ:
      return PROTOCOL_VERSION;
    case T_MOVE:  // speed_mm_s, telemetry_period_ms, start_on_button: a Run's defaults
      if (field >= MV_TELEMETRY_PERIOD) ++field;
      // fall through
    case T_RUN: {
      static const int16_t run_defaults[8] = {0, 0, 0, 1, 70, 500, 100, 0};
      return run_defaults[field];
    }
    default:
      return 0;  // Event.arg, Result.distance_um
  }
}

const Schema* find_schema(uint8_t type) {
  for (uint8_t i = 0; i < N_SCHEMAS; ++i) {
    if (OC_BYTE(&kSchemas[i].type) == type) return &kSchemas[i];
  }
  return 0;
}

bool is_int_kind(uint8_t k) { return k < K_N_INT_KINDS; }

bool id_char(uint8_t c) {
  return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') ||
         c == '_' || c == '-';
}

// Number of code points of a valid UTF-8 string, or -1 if invalid (overlong forms, surrogates
// and values above U+10FFFF are invalid, as in CPython's decoder).
#if ODOCAL_DECODE_ROBOT_MESSAGES
int utf8_chars(const uint8_t* s, uint32_t n) {
  int chars = 0;
  uint32_t i = 0;
  while (i < n) {
    const uint8_t c = s[i];
    uint8_t extra;
    uint32_t cp;
    if (c < 0x80) {
      extra = 0;
      cp = c;
    } else if (c >= 0xC2 && c <= 0xDF) {
      extra = 1;
      cp = c & 0x1F;
    } else if (c >= 0xE0 && c <= 0xEF) {
      extra = 2;
      cp = c & 0x0F;
    } else if (c >= 0xF0 && c <= 0xF4) {
      extra = 3;
      cp = c & 0x07;
    } else {
      return -1;
    }
    if (n - i - 1 < extra) return -1;
    for (uint8_t k = 1; k <= extra; ++k) {
      const uint8_t cc = s[i + k];
      if ((cc & 0xC0) != 0x80) return -1;
      cp = (cp << 6) | (cc & 0x3F);
    }
    if ((extra == 2 && (cp < 0x800 || (cp >= 0xD800 && cp <= 0xDFFF))) ||
        (extra == 3 && (cp < 0x10000 || cp > 0x10FFFF))) {
      return -1;
    }
    i += 1u + extra;
    ++chars;
  }
  return chars;
}
#endif

}  // namespace

const char* frame_status_name(FrameStatus s) {
  switch (s) {
    case FS_OK: return "ok";
    case FS_OVERSIZE: return "oversize";
    case FS_BAD_COBS: return "bad_cobs";
    case FS_TRUNCATED: return "truncated";
    case FS_BAD_CRC: return "bad_crc";
    case FS_UNKNOWN_TYPE: return "unknown_type";
    case FS_BAD_PAYLOAD: return "bad_payload";
    default: return "?";
  }
}

void Message::clear(uint8_t t, uint16_t s) {
  memset(this, 0, sizeof(*this));
  type = t;
  seq = s;
}

bool known_type(uint8_t type) { return find_schema(type) != 0; }

uint8_t int_field_count(uint8_t type) {
  const Schema* sc = find_schema(type);
  if (!sc) return 0;
  uint8_t n = 0;
  const uint8_t nf = OC_BYTE(&sc->n_fields);
  for (uint8_t i = 0; i < nf; ++i) n += is_int_kind(OC_BYTE(&sc->kinds[i])) ? 1 : 0;
  return n;
}

uint8_t text_field_count(uint8_t type) {
  const Schema* sc = find_schema(type);
  if (!sc) return 0;
  uint8_t n = 0;
  const uint8_t nf = OC_BYTE(&sc->n_fields);
  for (uint8_t i = 0; i < nf; ++i) {
    const uint8_t k = OC_BYTE(&sc->kinds[i]);
    n += (k == K_ID || k == K_VTEXT) ? 1 : 0;
  }
  return n;
}

size_t encode_payload(const Message& m, uint8_t* out, size_t cap) {
  const Schema* sc = find_schema(m.type);
  if (!sc) return 0;
  const uint8_t nf = OC_BYTE(&sc->n_fields);
  MpWriter w(out, cap);
  w.array(static_cast<uint16_t>(nf + 2));
  w.uint(m.type);
  w.uint(m.seq);
  uint8_t iv = 0, it = 0;
  for (uint8_t i = 0; i < nf; ++i) {
    const uint8_t k = OC_BYTE(&sc->kinds[i]);
    if (k == K_U32) {  // (the only kind whose values do not all fit an int32)
      w.uint(m.u(iv++));
    } else if (is_int_kind(k)) {
      w.sint(m.v[iv++]);
    } else if (k == K_SENSORS) {
      w.array(N_SENSORS);
      for (uint8_t j = 0; j < N_SENSORS; ++j) w.uint(m.sensors[j]);
    } else {
      const char* t = m.text[it++];
      w.str(t, static_cast<uint8_t>(strlen(t)));
    }
  }
  return w.ok() ? w.size() : 0;
}

uint8_t encode_frame(const Message& m, uint8_t* out) {
  uint8_t raw[MAX_FRAME_BYTES + 2];
  const size_t n = encode_payload(m, raw, MAX_FRAME_BYTES);
  if (n == 0) return 0;
  const uint16_t crc = crc16(raw, n);
  raw[n] = static_cast<uint8_t>(crc >> 8);
  raw[n + 1] = static_cast<uint8_t>(crc & 0xFF);
  const size_t body = cobs_encode(raw, n + 2, out, MAX_BODY_BYTES);
  if (body == 0) return 0;
  out[body] = 0;
  return static_cast<uint8_t>(body + 1);
}

FrameStatus decode_payload(const uint8_t* p, size_t len, Message* m) {
  m->clear(0, 0);
  MpReader r(p, len);
  uint32_t n;
  if (r.array(&n) != MpReader::OK || n == 0) return FS_BAD_PAYLOAD;
  MpInt x;
  if (r.integer(&x) != MpReader::OK) return FS_BAD_PAYLOAD;
  const Schema* sc = (x.neg || !x.in_range(0, 255)) ? 0 : find_schema(static_cast<uint8_t>(x.mag));
#if !ODOCAL_DECODE_ROBOT_MESSAGES
  if (x.mag >= T_HELLO) sc = 0;
#endif
  if (!sc) {
    if (n >= 2 && r.integer(&x) == MpReader::OK && x.in_range(0, 65535)) {
      m->seq = static_cast<uint16_t>(x.mag);
    }
    return FS_UNKNOWN_TYPE;
  }
  const uint8_t type = static_cast<uint8_t>(x.mag);
  const uint8_t nf = OC_BYTE(&sc->n_fields);
  const uint8_t nreq = OC_BYTE(&sc->n_required);
  if (n < 2u + nreq || n > 2u + nf) return FS_BAD_PAYLOAD;
  if (r.integer(&x) != MpReader::OK || !x.in_range(0, 65535)) return FS_BAD_PAYLOAD;
  m->type = type;
  m->seq = static_cast<uint16_t>(x.mag);
  const uint8_t present = static_cast<uint8_t>(n - 2);
  uint8_t iv = 0, it = 0;
  for (uint8_t i = 0; i < nf; ++i) {
    const uint8_t k = OC_BYTE(&sc->kinds[i]);
    if (i >= present) {  // an omitted trailing field takes its default (all are integers)
      m->v[iv++] = field_default(type, i);
      continue;
    }
    if (is_int_kind(k)) {
      if (r.integer(&x) != MpReader::OK) return FS_BAD_PAYLOAD;
      if (!x.in_range(static_cast<int32_t>(OC_DWORD(&kLo[k])), OC_DWORD(&kHi[k]))) {
        return FS_BAD_PAYLOAD;
      }
      m->v[iv++] = x.bits();
    } else {
#if ODOCAL_DECODE_ROBOT_MESSAGES
      if (k == K_SENSORS) {
        uint32_t na;
        if (r.array(&na) != MpReader::OK || na != N_SENSORS) return FS_BAD_PAYLOAD;
        for (uint8_t j = 0; j < N_SENSORS; ++j) {
          if (r.integer(&x) != MpReader::OK || !x.in_range(0, 1000)) return FS_BAD_PAYLOAD;
          m->sensors[j] = static_cast<uint16_t>(x.mag);
        }
        continue;
      }
#endif
      const uint8_t* s;
      uint32_t sn;
      if (r.str(&s, &sn) != MpReader::OK) return FS_BAD_PAYLOAD;
      if (k == K_ID) {
        if (sn < 1 || sn > ROBOT_ID_MAX) return FS_BAD_PAYLOAD;
        for (uint32_t j = 0; j < sn; ++j) {
          if (!id_char(s[j])) return FS_BAD_PAYLOAD;
        }
      } else {
#if ODOCAL_DECODE_ROBOT_MESSAGES
        const int chars = utf8_chars(s, sn);
        if (chars < 0 || chars > MAX_TEXT_CHARS || memchr(s, 0, sn)) return FS_BAD_PAYLOAD;
#else
        return FS_BAD_PAYLOAD;  // not reached: only robot -> host messages carry free text
#endif
      }
      memcpy(m->text[it], s, sn);  // ids <= 8 bytes, versions <= 4 * 12 = MAX_TEXT bytes
      m->text[it][sn] = 0;
      ++it;
    }
  }
  if (!r.at_end()) return FS_BAD_PAYLOAD;
  return FS_OK;
}

FrameStatus decode_frame(const uint8_t* body, size_t len, Message* m) {
  if (len + 1 > MAX_FRAME_BYTES) return FS_OVERSIZE;
  uint8_t raw[MAX_FRAME_BYTES];
  const int n = cobs_decode(body, len, raw, sizeof(raw));
  if (n < 0) return FS_BAD_COBS;
  if (n < 4) return FS_TRUNCATED;  // smallest payload [t, s] is 3 bytes, plus 2 of CRC
  const size_t pl = static_cast<size_t>(n) - 2;
  const uint16_t crc = static_cast<uint16_t>((raw[pl] << 8) | raw[pl + 1]);
  if (crc16(raw, pl) != crc) return FS_BAD_CRC;
  return decode_payload(raw, pl, m);
}

bool FrameDecoder::feed(uint8_t byte, Message* m, FrameStatus* status) {
  if (byte != 0) {
    if (overflow_) return false;
    if (len_ + 1u + 1u > MAX_FRAME_BYTES) {  // would exceed the frame limit with its delimiter
      overflow_ = true;
      len_ = 0;
      return false;
    }
    buf_[len_++] = byte;
    return false;
  }
  const bool overflow = overflow_;
  const uint8_t n = len_;
  overflow_ = false;
  len_ = 0;
  if (overflow) {
    *status = FS_OVERSIZE;
  } else if (n == 0) {
    return false;
  } else {
    *status = decode_frame(buf_, n, m);
  }
  if (*status == FS_OK) {
    ++frames;
  } else {
    ++dropped[*status];
  }
  return true;
}

uint16_t FrameDecoder::dropped_total() const {
  uint16_t t = 0;
  for (uint8_t i = 1; i < FS_COUNT; ++i) t = static_cast<uint16_t>(t + dropped[i]);
  return t;
}

}  // namespace odocal
