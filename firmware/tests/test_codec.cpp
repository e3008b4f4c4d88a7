// Codec tests: CRC, COBS, MessagePack, and every golden vector of schemas/serial_vectors.json
// decoded, compared field by field, and re-encoded byte for byte; every invalid frame rejected
// with the expected kind.
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <sstream>

#include "../odocal3pi/src/cobs.h"
#include "../odocal3pi/src/crc16.h"
#include "../odocal3pi/src/msgpack_lite.h"
#include "../odocal3pi/src/protocol.h"
#include "check.h"
#include "json_lite.h"

using namespace odocal;

namespace {

std::string vectors_path() {
  const char* p = std::getenv("ODOCAL_VECTORS");
  return p ? p : "../schemas/serial_vectors.json";
}

json::Value load_vectors() {
  std::ifstream f(vectors_path());
  if (!f) {
    t::fail(__FILE__, __LINE__, "cannot open " + vectors_path());
    return json::Value();
  }
  std::stringstream ss;
  ss << f.rdbuf();
  return json::parse(ss.str());
}

std::vector<uint8_t> unhex(const std::string& h) {
  std::vector<uint8_t> out;
  for (size_t i = 0; i + 1 < h.size(); i += 2)
    out.push_back(static_cast<uint8_t>(std::stoul(h.substr(i, 2), nullptr, 16)));
  return out;
}

std::string hex(const uint8_t* p, size_t n) {
  static const char* d = "0123456789abcdef";
  std::string s;
  for (size_t i = 0; i < n; ++i) {
    s += d[p[i] >> 4];
    s += d[p[i] & 15];
  }
  return s;
}

// Field names after seq, in wire order, as schemas/serial_protocol.py names them.
const std::map<int, std::vector<std::string>>& names() {
  static const std::map<int, std::vector<std::string>> n = {
      {T_HELLO_REQ, {"protocol_version"}},
      {T_PARAMS_GET, {}},
      {T_PARAMS_SET,
       {"version", "wheel_radius_left_um", "wheel_radius_right_um", "half_wheelbase_um",
        "counts_per_rev_milli"}},
      {T_RUN,
       {"run_id", "procedure", "direction", "laps", "speed_mm_s", "size_mm",
        "telemetry_period_ms", "start_on_button"}},
      {T_STOP, {}},
      {T_SET_ID, {"robot_id"}},
      {T_MOVE,
       {"run_id", "turn_cdeg", "distance_mm", "final_turn_cdeg", "speed_mm_s",
        "telemetry_period_ms", "start_on_button"}},
      {T_HELLO,
       {"protocol_version", "firmware_version", "robot_id", "edition", "state", "params_version",
        "wheel_radius_left_um", "wheel_radius_right_um", "half_wheelbase_um",
        "counts_per_rev_milli"}},
      {T_PARAMS,
       {"ref_seq", "version", "wheel_radius_left_um", "wheel_radius_right_um",
        "half_wheelbase_um", "counts_per_rev_milli"}},
      {T_ACCEPT, {"ref_seq", "run_id"}},
      {T_REJECT, {"ref_seq", "reason"}},
      {T_TELEMETRY,
       {"t_ms", "counts_left", "counts_right", "x_um", "y_um", "theta_urad", "sensors"}},
      {T_EVENT, {"run_id", "kind", "t_ms", "counts_left", "counts_right", "arg"}},
      {T_SEGMENT, {"run_id", "index", "kind", "delta_left", "delta_right", "duration_ms"}},
      {T_RESULT,
       {"run_id", "procedure", "status", "n_segments", "x_um", "y_um", "theta_urad",
        "distance_um"}},
      {T_ERROR, {"ref_seq", "code"}},
      {T_ACK, {"ref_seq"}},
      {T_CROSSING, {"run_id", "fix", "line", "sensor", "counts_left", "counts_right"}},
  };
  return n;
}

// Fill a Message from a vector's "fields" (checking the names and their order).
bool message_from_fields(int code, const json::Value& fields, Message* m, std::string* why) {
  const auto it = names().find(code);
  if (it == names().end()) {
    *why = "no names for type";
    return false;
  }
  const auto& want = it->second;
  if (fields.obj.size() != want.size() + 1 || fields.obj[0].first != "seq") {
    *why = "field count/seq";
    return false;
  }
  m->clear(static_cast<uint8_t>(code), static_cast<uint16_t>(fields.obj[0].second.i));
  uint8_t iv = 0, it_text = 0;
  for (size_t k = 0; k < want.size(); ++k) {
    const auto& kv = fields.obj[k + 1];
    if (kv.first != want[k]) {
      *why = "field " + kv.first + " where " + want[k] + " expected";
      return false;
    }
    const json::Value& v = kv.second;
    if (v.type == json::Value::INT) {
      m->v[iv++] = static_cast<int32_t>(static_cast<uint32_t>(v.i & 0xFFFFFFFFll));
    } else if (v.type == json::Value::STR) {
      std::strncpy(m->text[it_text++], v.s.c_str(), MAX_TEXT);
    } else if (v.type == json::Value::ARR) {
      for (size_t j = 0; j < N_SENSORS && j < v.arr.size(); ++j)
        m->sensors[j] = static_cast<uint16_t>(v.arr[j].i);
    }
  }
  if (iv != int_field_count(static_cast<uint8_t>(code)) ||
      it_text != text_field_count(static_cast<uint8_t>(code))) {
    *why = "int/text field counts differ from the firmware's schema";
    return false;
  }
  return true;
}

bool same_message(const Message& a, const Message& b) {
  if (a.type != b.type || a.seq != b.seq) return false;
  for (uint8_t i = 0; i < MAX_INT_FIELDS; ++i)
    if (a.v[i] != b.v[i]) return false;
  for (uint8_t i = 0; i < MAX_TEXT_FIELDS; ++i)
    if (std::strcmp(a.text[i], b.text[i]) != 0) return false;
  for (uint8_t i = 0; i < N_SENSORS; ++i)
    if (a.sensors[i] != b.sensors[i]) return false;
  return true;
}

FrameStatus feed_all(FrameDecoder& d, const std::vector<uint8_t>& bytes, Message* m, int* n) {
  FrameStatus st = FS_OK, last = FS_OK;
  *n = 0;
  for (uint8_t b : bytes) {
    if (d.feed(b, m, &st)) {
      ++*n;
      last = st;
    }
  }
  return last;
}

std::vector<uint8_t> frame_of_payload(const std::vector<uint8_t>& payload) {
  std::vector<uint8_t> raw(payload);
  const uint16_t crc = crc16(raw.data(), raw.size());
  raw.push_back(static_cast<uint8_t>(crc >> 8));
  raw.push_back(static_cast<uint8_t>(crc & 0xFF));
  std::vector<uint8_t> out(cobs_max_encoded(raw.size()) + 1);
  const size_t n = cobs_encode(raw.data(), raw.size(), out.data(), out.size());
  out.resize(n);
  out.push_back(0);
  return out;
}

FrameStatus decode_payload_bytes(const std::vector<uint8_t>& payload, Message* m) {
  return decode_payload(payload.data(), payload.size(), m);
}

}  // namespace

TEST(crc16_check_value) {
  const uint8_t s[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  CHECK_EQ(crc16(s, 9), 0x29B1);
  CHECK_EQ(crc16(s, 0), 0xFFFF);
}

TEST(cobs_matches_python_package) {
  // Expected encodings from the Python `cobs` package (cobs.cobs.encode).
  struct C {
    std::vector<uint8_t> in;
    std::string out;
  };
  std::vector<uint8_t> ones254(254, 1), ones255(255, 1), ones254z(254, 1);
  ones254z.push_back(0);
  const std::vector<C> cases = {
      {{}, "01"},
      {{0}, "0101"},
      {{0, 0}, "010101"},
      {{0x11, 0x22, 0x00, 0x33}, "03112202" "33"},
      {ones254, "ff" + std::string(508, '0')},
      {ones255, ""},
      {ones254z, ""},
  };
  for (const C& c : cases) {
    uint8_t buf[300];
    const size_t n = cobs_encode(c.in.data(), c.in.size(), buf, sizeof(buf));
    if (c.in == ones254) {
      CHECK_EQ(n, 255u);
      CHECK_EQ(buf[0], 0xFF);
    } else if (c.in == ones255) {
      CHECK_EQ(n, 257u);  // ff + 254 bytes, 02 01
      CHECK_EQ(buf[255], 0x02);
    } else if (c.in == ones254z) {
      CHECK_EQ(n, 257u);  // ff + 254 bytes, 01 01
      CHECK_EQ(buf[255], 0x01);
      CHECK_EQ(buf[256], 0x01);
    } else {
      CHECK_EQ(hex(buf, n), c.out);
    }
    uint8_t back[300];
    const int m = cobs_decode(buf, n, back, sizeof(back));
    CHECK_EQ(m, static_cast<int>(c.in.size()));
    CHECK(m >= 0 && std::memcmp(back, c.in.data(), c.in.size()) == 0);
    // every byte of an encoding is non-zero
    CHECK(std::memchr(buf, 0, n) == nullptr);
  }
  uint8_t out[8];
  const uint8_t bad1[] = {0x03, 0x01};        // length code past the end
  const uint8_t bad2[] = {0x02, 0x00};        // zero byte inside
  const uint8_t ok1[] = {0x01};               // empty
  CHECK_EQ(cobs_decode(bad1, 2, out, 8), -1);
  CHECK_EQ(cobs_decode(bad2, 2, out, 8), -1);
  CHECK_EQ(cobs_decode(ok1, 1, out, 8), 0);
  CHECK_EQ(cobs_encode(ok1, 1, out, 1), 0u);  // no room
}

TEST(msgpack_shortest_ints) {
  struct C {
    int64_t v;
    bool sgn;
    std::string hex;
  };
  const std::vector<C> cases = {
      {0, false, "00"},          {127, false, "7f"},         {128, false, "cc80"},
      {255, false, "ccff"},      {256, false, "cd0100"},     {65535, false, "cdffff"},
      {65536, false, "ce00010000"}, {4294967295ll, false, "ceffffffff"},
      {-1, true, "ff"},          {-32, true, "e0"},          {-33, true, "d0df"},
      {-128, true, "d080"},      {-129, true, "d1ff7f"},     {-32768, true, "d18000"},
      {-32769, true, "d2ffff7fff"}, {-2147483648ll, true, "d280000000"},
      {5, true, "05"},           {2147483647ll, true, "ce7fffffff"},
  };
  for (const C& c : cases) {
    uint8_t buf[8];
    MpWriter w(buf, sizeof(buf));
    if (c.sgn)
      w.sint(static_cast<int32_t>(c.v));
    else
      w.uint(static_cast<uint32_t>(c.v));
    CHECK_EQ(hex(buf, w.size()), c.hex);
    MpReader r(buf, w.size());
    MpInt x;
    CHECK(r.integer(&x) == MpReader::OK);
    CHECK_EQ(static_cast<int64_t>(x.neg ? -static_cast<int64_t>(x.mag) : x.mag), c.v);
    CHECK(r.at_end());
  }
  // wide forms decode by value (msgspec accepts any width)
  const uint8_t u64[] = {0xCF, 0, 0, 0, 0, 0, 0, 0, 7};
  const uint8_t i64n[] = {0xD3, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFE};
  const uint8_t i64big[] = {0xD3, 0xFF, 0xFF, 0xFF, 0xFE, 0, 0, 0, 0};
  const uint8_t u64big[] = {0xCF, 0, 0, 0, 1, 0, 0, 0, 0};
  MpInt x;
  MpReader(u64, 9).integer(&x);
  CHECK(!x.neg && !x.wide && x.mag == 7);
  MpReader(i64n, 9).integer(&x);
  CHECK(x.neg && !x.wide && x.mag == 2);
  MpReader(i64big, 9).integer(&x);
  CHECK(x.wide);
  MpReader(u64big, 9).integer(&x);
  CHECK(x.wide);
  CHECK(!x.in_range(0, 4294967295ul));
}

TEST(golden_valid_vectors_roundtrip) {
  const json::Value vec = load_vectors();
  if (vec.type != json::Value::OBJ) return;
  CHECK_EQ(vec["protocol_version"].i, PROTOCOL_VERSION);
  int n = 0;
  for (const json::Value& v : vec["valid"].arr) {
    const std::string name = v["name"].s;
    const std::vector<uint8_t> frame = unhex(v["frame"].s);
    CHECK_MSG(frame.size() <= MAX_FRAME_BYTES, name + ": frame over 64 bytes");
    // decode through the incremental decoder, as the robot does
    FrameDecoder d;
    Message got;
    int frames;
    const FrameStatus st = feed_all(d, frame, &got, &frames);
    CHECK_MSG(frames == 1 && st == FS_OK,
              name + ": decode status " + frame_status_name(st));
    CHECK_EQ(d.frames, 1);
    // the fields are those of the vector
    Message want;
    std::string why;
    const bool built = message_from_fields(static_cast<int>(v["code"].i), v["fields"], &want, &why);
    CHECK_MSG(built, name + ": " + why);
    CHECK_MSG(same_message(got, want), name + ": decoded fields differ");
    // encode from the fields and from the decoded message: the same bytes
    uint8_t out[MAX_FRAME_BYTES];
    const uint8_t len = encode_frame(want, out);
    CHECK_MSG(hex(out, len) == v["frame"].s,
              name + ": encoded " + hex(out, len) + " want " + v["frame"].s);
    const uint8_t len2 = encode_frame(got, out);
    CHECK_MSG(hex(out, len2) == v["frame"].s, name + ": re-encoded differs");
    ++n;
  }
  CHECK(n >= 16);
}

TEST(golden_invalid_vectors_rejected) {
  const json::Value vec = load_vectors();
  if (vec.type != json::Value::OBJ) return;
  int n = 0;
  for (const json::Value& v : vec["invalid"].arr) {
    const std::string name = v["name"].s, want = v["reject"].s;
    FrameDecoder d;
    Message m;
    int frames;
    const FrameStatus st = feed_all(d, unhex(v["frame"].s), &m, &frames);
    CHECK_MSG(frames == 1, name + ": frames " + std::to_string(frames));
    CHECK_MSG(std::string(frame_status_name(st)) == want,
              name + ": got " + frame_status_name(st) + " want " + want);
    CHECK_EQ(d.frames, 0);
    CHECK_EQ(d.dropped_total(), 1);
    // decode_frame on the body agrees (oversize included)
    std::vector<uint8_t> body = unhex(v["frame"].s);
    body.pop_back();
    CHECK_MSG(std::string(frame_status_name(decode_frame(body.data(), body.size(), &m))) == want,
              name + ": decode_frame kind");
    ++n;
  }
  CHECK(n >= 7);
}

TEST(decoder_resyncs_and_counts) {
  // garbage, an empty frame, a good frame, a bad CRC frame, an oversize run, a good frame
  Message hr;
  hr.clear(T_HELLO_REQ, 9);
  hr.v[0] = 1;
  uint8_t good[MAX_FRAME_BYTES];
  const uint8_t n = encode_frame(hr, good);
  std::vector<uint8_t> stream = {0x55, 0x66, 0x00, 0x00};
  stream.insert(stream.end(), good, good + n);
  std::vector<uint8_t> bad(good, good + n);
  bad[2] ^= 0x40;
  stream.insert(stream.end(), bad.begin(), bad.end());
  stream.insert(stream.end(), 200, 0x42);
  stream.push_back(0);
  stream.insert(stream.end(), good, good + n);
  FrameDecoder d;
  Message m;
  FrameStatus st;
  int ok = 0;
  for (uint8_t b : stream)
    if (d.feed(b, &m, &st) && st == FS_OK) {
      ++ok;
      CHECK_EQ(m.type, T_HELLO_REQ);
      CHECK_EQ(m.seq, 9);
    }
  CHECK_EQ(ok, 2);
  CHECK_EQ(d.frames, 2);
  CHECK_EQ(d.dropped[FS_BAD_COBS] + d.dropped[FS_TRUNCATED] + d.dropped[FS_BAD_CRC], 2);
  CHECK_EQ(d.dropped[FS_OVERSIZE], 1);
  // a 63-byte body is the largest accepted; 64 is oversize
  std::vector<uint8_t> b63(63, 0x01), b64(64, 0x01);
  b63.push_back(0);
  b64.push_back(0);
  FrameDecoder d2;
  feed_all(d2, b63, &m, &ok);
  CHECK_EQ(d2.dropped[FS_OVERSIZE], 0);
  feed_all(d2, b64, &m, &ok);
  CHECK_EQ(d2.dropped[FS_OVERSIZE], 1);
}

TEST(payload_rules_match_msgspec) {
  // Cases checked against schemas/serial_protocol.decode_frame (msgspec) by hand.
  Message m;
  CHECK_EQ(decode_payload_bytes({0x92, 0x01, 0x01}, &m), FS_OK);  // HelloReq default version
  CHECK_EQ(m.v[0], 1);
  CHECK_EQ(decode_payload_bytes({0x92, 0xCC, 0x01, 0x01}, &m), FS_OK);  // wide type form
  CHECK_EQ(decode_payload_bytes({0xDC, 0x00, 0x02, 0x02, 0x01}, &m), FS_OK);  // array16
  CHECK_EQ(decode_payload_bytes({0x94, 0x01, 0x01, 0x01, 0x01}, &m), FS_BAD_PAYLOAD);  // extra
  CHECK_EQ(decode_payload_bytes({0x91, 0x02}, &m), FS_BAD_PAYLOAD);  // no seq
  CHECK_EQ(decode_payload_bytes({0x91, 0x63}, &m), FS_UNKNOWN_TYPE);
  CHECK_EQ(decode_payload_bytes({0x92, 0xFF, 0x01}, &m), FS_UNKNOWN_TYPE);  // type -1
  CHECK_EQ(decode_payload_bytes({0x92, 0xCD, 0x01, 0x00, 0x01}, &m), FS_UNKNOWN_TYPE);  // 256
  CHECK_EQ(decode_payload_bytes({0x92, 0xA1, 'a', 0x01}, &m), FS_BAD_PAYLOAD);  // type str
  CHECK_EQ(decode_payload_bytes({0x92, 0x02, 0x01, 0x00}, &m), FS_BAD_PAYLOAD);  // trailing
  CHECK_EQ(decode_payload_bytes({0x92, 0x02, 0xFF}, &m), FS_BAD_PAYLOAD);        // seq -1
  CHECK_EQ(decode_payload_bytes({0x92, 0x05, 0xC3}, &m), FS_BAD_PAYLOAD);        // bool
  CHECK_EQ(decode_payload_bytes({0x92, 0x05, 0xC0}, &m), FS_BAD_PAYLOAD);        // nil
  CHECK_EQ(decode_payload_bytes({0x92, 0x05, 0xCA, 0, 0, 0, 0}, &m), FS_BAD_PAYLOAD);  // float
  CHECK_EQ(decode_payload_bytes({0x81, 0x01, 0x01}, &m), FS_BAD_PAYLOAD);  // map
  CHECK_EQ(decode_payload_bytes({0x93, 0x06, 0x01, 0xDB, 0, 0, 0, 1, 'A'}, &m), FS_OK);  // str32
  CHECK_EQ(decode_payload_bytes({0x93, 0x06, 0x01, 0xC4, 0x01, 'A'}, &m), FS_BAD_PAYLOAD);  // bin
  CHECK_EQ(decode_payload_bytes({0x93, 0x06, 0x01, 0xA2, 'a', '!'}, &m), FS_BAD_PAYLOAD);
  CHECK_EQ(decode_payload_bytes({0x93, 0x06, 0x01, 0xA0}, &m), FS_BAD_PAYLOAD);  // empty id
  CHECK_EQ(decode_payload_bytes({0x93, 0x06, 0x01, 0xA9, 'a', 'a', 'a', 'a', 'a', 'a', 'a', 'a',
                                 'a'},
                                &m),
           FS_BAD_PAYLOAD);  // 9 chars
  CHECK_EQ(decode_payload_bytes({0x93, 0x06, 0x01, 0xA1, 0xFF}, &m), FS_BAD_PAYLOAD);  // utf-8
  // Run with only the required fields takes the defaults
  CHECK_EQ(decode_payload_bytes({0x95, 0x04, 0x01, 0x01, 0x00, 0x00}, &m), FS_OK);
  CHECK_EQ(m.v[RUN_LAPS], 1);
  CHECK_EQ(m.v[RUN_SPEED], 70);
  CHECK_EQ(m.v[RUN_SIZE], 500);
  CHECK_EQ(m.v[RUN_TELEMETRY_PERIOD], 100);
  CHECK_EQ(m.v[RUN_START_ON_BUTTON], 0);
  CHECK_EQ(decode_payload_bytes({0x94, 0x04, 0x01, 0x01, 0x00}, &m), FS_BAD_PAYLOAD);
  CHECK_EQ(decode_payload_bytes({0x96, 0x04, 0x01, 0x01, 0x00, 0x00, 0x00}, &m),
           FS_BAD_PAYLOAD);  // laps 0
  CHECK_EQ(decode_payload_bytes({0x96, 0x04, 0x01, 0x01, 0x06, 0x00, 0x01}, &m),
           FS_BAD_PAYLOAD);  // procedure 6
  CHECK_EQ(decode_payload_bytes({0x96, 0x04, 0x01, 0x01, 0x05, 0x00, 0x01}, &m),
           FS_OK);  // procedure 5 decodes (the robot refuses it: bad argument)
  CHECK_EQ(m.v[RUN_PROCEDURE], PROC_MOVE);
  CHECK_EQ(decode_payload_bytes({0x96, 0x04, 0x01, 0x01, 0x03, 0x00, 0x01}, &m), FS_OK);
  CHECK_EQ(m.v[RUN_PROCEDURE], PROC_UMBMARK_TARGET);
  // a robot message with a 4-element sensors array is rejected
  CHECK_EQ(decode_payload_bytes({0x98, 0x14, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x94, 0x01,
                                 0x01, 0x01, 0x01},
                                &m),
           FS_BAD_PAYLOAD);
  // non-ASCII firmware version: 12 characters of 2 bytes are fine, 13 are not
  std::vector<uint8_t> hello = {0x9C, 0x10, 0x01, 0x01, 0xB8};
  for (int i = 0; i < 12; ++i) {
    hello.push_back(0xC3);
    hello.push_back(0xA9);
  }
  const std::vector<uint8_t> tail = {0xA1, 'a', 0, 0, 0, 1, 1, 1, 1};
  std::vector<uint8_t> h12 = hello;
  h12.insert(h12.end(), tail.begin(), tail.end());
  CHECK_EQ(decode_payload_bytes(h12, &m), FS_OK);
  uint8_t out[MAX_FRAME_BYTES];
  CHECK(encode_frame(m, out) == frame_of_payload(h12).size());
  std::vector<uint8_t> h13 = hello;
  h13[4] = 0xBA;
  h13.push_back(0xC3);
  h13.push_back(0xA9);
  h13.insert(h13.end(), tail.begin(), tail.end());
  CHECK_EQ(decode_payload_bytes(h13, &m), FS_BAD_PAYLOAD);
}

TEST(encoder_refuses_oversize_frames) {
  Message m;
  m.clear(T_HELLO, 65535);
  std::memset(m.text[0], 'v', MAX_TEXT);  // 48 bytes of version: far too long for one frame
  m.text[0][MAX_TEXT] = 0;
  std::strcpy(m.text[1], "abcdefgh");
  uint8_t out[MAX_FRAME_BYTES];
  CHECK_EQ(encode_frame(m, out), 0);
  m.text[0][12] = 0;
  // the largest Hello the schema allows still fits: 12-char version, 8-char id, widest ints
  for (int i = HELLO_RADIUS_LEFT; i <= HELLO_COUNTS_MILLI; ++i) m.v[i] = -2147483647 - 1;
  m.v[HELLO_PROTOCOL_VERSION] = 255;
  m.v[HELLO_EDITION] = 2;
  m.v[HELLO_STATE] = 2;
  m.v[HELLO_PARAMS_VERSION] = 2147483647;
  const uint8_t n = encode_frame(m, out);
  CHECK(n > 0 && n <= MAX_FRAME_BYTES);
  CHECK_EQ(out[n - 1], 0);
}
