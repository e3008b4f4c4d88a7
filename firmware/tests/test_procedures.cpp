// The firmware core's protocol handling and procedures, run against the kinematic plant.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>

#include "../odocal3pi/src/cobs.h"
#include "../odocal3pi/src/crc16.h"
#include "../odocal3pi/src/procedures.h"
#include "check.h"
#include "fakes.h"
#include "plant.h"

using namespace odocal;

namespace {

const double PI = 3.14159265358979323846;

Message mk(uint8_t type, uint16_t seq, std::initializer_list<int64_t> ints = {}) {
  Message m;
  m.clear(type, seq);
  uint8_t i = 0;
  for (int64_t v : ints) m.v[i++] = static_cast<int32_t>(static_cast<uint32_t>(v & 0xFFFFFFFF));
  return m;
}

Message run_msg(uint16_t seq, uint32_t run_id, int procedure, int direction, int laps = 1,
                int speed = 70, int size = 500, int telemetry = 100, int button = 0) {
  return mk(T_RUN, seq, {run_id, procedure, direction, laps, speed, size, telemetry, button});
}

Params nominal() {
  Params p = datasheet_params();
  p.counts_milli = 358300;  // the scenario's rounded datasheet value
  return p;
}

struct Fixture {
  RamEeprom ee;
  FrameLog log;
  plant::Rig rig;
  explicit Fixture(plant::Track track = plant::Track(), plant::Body body = plant::Body(),
                   bool provision = true, Params params = nominal())
      : rig(body, track, ee, log) {
    if (provision) ParamsStore(ee).store("r01", params);
    rig.boot();
  }
  const std::vector<Message>& msgs() const { return log.msgs; }
};

std::string name(const Message& m) {
  static const char* ev[] = {"run_start", "tick", "segment_end", "run_end", "run_abort",
                             "waiting_button"};
  switch (m.type) {
    case T_HELLO: return "Hello";
    case T_PARAMS: return "Params";
    case T_ACCEPT: return "Accept";
    case T_REJECT: return "Reject(" + std::to_string(m.v[REJECT_REASON]) + ")";
    case T_TELEMETRY: return "Telemetry";
    case T_EVENT: return std::string("Event(") + ev[m.v[EV_KIND]] + ")";
    case T_SEGMENT: return "Segment(" + std::to_string(m.v[SEG_INDEX]) + ")";
    case T_RESULT: return "Result(" + std::to_string(m.v[RES_STATUS]) + ")";
    case T_ERROR: return "Error(" + std::to_string(m.v[ERR_CODE]) + ")";
    case T_ACK: return "Ack";
    case T_CROSSING: return "Crossing(" + std::to_string(m.v[CR_FIX]) + ")";
    default: return "?" + std::to_string(m.type);
  }
}

// Message names in order, telemetry and tick events left out, runs of a name collapsed.
std::string shape(const std::vector<Message>& ms, bool with_telemetry = false) {
  std::string out, prev;
  for (const Message& m : ms) {
    if (!with_telemetry && (m.type == T_TELEMETRY || (m.type == T_EVENT && m.v[EV_KIND] == EV_TICK)))
      continue;
    const std::string n = name(m);
    if (n == prev) continue;
    out += (out.empty() ? "" : " ") + n;
    prev = n;
  }
  return out;
}

std::vector<Message> of_type(const std::vector<Message>& ms, uint8_t type, int kind = -1) {
  std::vector<Message> out;
  for (const Message& m : ms)
    if (m.type == type && (kind < 0 || m.v[EV_KIND] == kind)) out.push_back(m);
  return out;
}

plant::Track circuit() {
  plant::Track t;
  t.kind = plant::Track::CIRCUIT;
  return t;
}

plant::Track strip() {
  plant::Track t;
  t.kind = plant::Track::LINEAR;
  return t;
}

void check_seqs(const std::vector<Message>& ms) {
  for (size_t i = 1; i < ms.size(); ++i)
    CHECK_EQ(static_cast<uint16_t>(ms[i].seq), static_cast<uint16_t>(ms[i - 1].seq + 1));
}

}  // namespace

// ------------------------------------------------------------------------- boot and hello
TEST(boot_with_provisioned_eeprom_sends_hello) {
  Fixture f;
  CHECK_EQ(shape(f.msgs()), "Hello");
  const Message& h = f.msgs()[0];
  CHECK_EQ(h.seq, 0);
  CHECK_EQ(std::string(h.text[1]), "r01");
  CHECK_EQ(std::string(h.text[0]), ODOCAL_FIRMWARE_VERSION);
  CHECK_EQ(h.v[HELLO_STATE], ST_IDLE);
  CHECK_EQ(h.v[HELLO_EDITION], ODOCAL_EDITION);
  CHECK_EQ(h.v[HELLO_COUNTS_MILLI], 358300);
  CHECK_EQ(h.v[HELLO_HALF_WHEELBASE], 42700);
}

TEST(boot_with_blank_eeprom_reports_and_uses_datasheet) {
  Fixture f(plant::Track(), plant::Body(), false);
  CHECK_EQ(shape(f.msgs()), "Error(4) Hello");
  CHECK_EQ(f.msgs()[0].v[ERR_REF_SEQ], 0);
  const Message& h = f.msgs()[1];
  CHECK_EQ(std::string(h.text[1]), "unknown");
  CHECK_EQ(h.v[HELLO_PARAMS_VERSION], 0);
  CHECK_EQ(h.v[HELLO_RADIUS_LEFT], 16000);
  CHECK_EQ(h.v[HELLO_COUNTS_MILLI], ODOCAL_COUNTS_PER_REV_MILLI);
  CHECK_EQ(f.ee.total_writes(), 0u);  // nothing written until asked
}

TEST(hello_request_and_protocol_version) {
  Fixture f;
  f.log.clear();
  f.rig.send(mk(T_HELLO_REQ, 7, {1}));
  CHECK_EQ(shape(f.msgs()), "Hello");
  f.log.clear();
  f.rig.send(mk(T_HELLO_REQ, 8, {2}));
  CHECK_EQ(shape(f.msgs()), "Reject(4) Hello");
  CHECK_EQ(f.msgs()[0].v[REJECT_REF_SEQ], 8);
}

TEST(bad_frames_answered_with_errors) {
  Fixture f;
  f.log.clear();
  std::vector<uint8_t> fr = frame_bytes(mk(T_PARAMS_GET, 3));
  fr[1] ^= 0x10;
  f.rig.fw.receive(fr.data(), fr.size(), f.rig.now_ms);
  // [99, 1] with a good CRC: unknown type
  Message unknown = mk(T_STOP, 1);
  std::vector<uint8_t> uf = frame_bytes(unknown);  // [5, 1] -> patch the type to 99
  uint8_t raw[8] = {0x92, 0x63, 0x01};
  const uint16_t crc = crc16(raw, 3);
  raw[3] = static_cast<uint8_t>(crc >> 8);
  raw[4] = static_cast<uint8_t>(crc);
  uf.assign(8, 0);
  uf.resize(cobs_encode(raw, 5, uf.data(), uf.size()));
  uf.push_back(0);
  f.rig.fw.receive(uf.data(), uf.size(), f.rig.now_ms);
  std::vector<uint8_t> junk(80, 0x11);
  junk.push_back(0);
  f.rig.fw.receive(junk.data(), junk.size(), f.rig.now_ms);
  CHECK_EQ(shape(f.msgs()), "Error(1) Error(2) Error(1)");
  CHECK_EQ(f.rig.fw.decoder().dropped_total(), 3);
  // and the link still works
  f.log.clear();
  f.rig.send(mk(T_PARAMS_GET, 4));
  CHECK_EQ(shape(f.msgs()), "Params");
  CHECK_EQ(f.msgs()[0].v[P_REF_SEQ], 4);
}

TEST(robot_message_sent_to_robot_is_unknown_type) {
  Fixture f;
  f.log.clear();
  f.rig.send(mk(T_ACK, 12, {3}));
  CHECK_EQ(shape(f.msgs()), "Error(2)");
  CHECK_EQ(f.msgs()[0].v[ERR_REF_SEQ], 12);  // host build decodes robot messages (see protocol.cpp)
}

// ----------------------------------------------------------------------- params and identity
TEST(params_set_stores_validates_and_reads_back) {
  Fixture f;
  f.log.clear();
  const uint32_t w0 = f.ee.total_writes();
  f.rig.send(mk(T_PARAMS_SET, 20, {5, 16210, 16270, 42950, 358331}));
  CHECK_EQ(shape(f.msgs()), "Params");
  const Message& p = f.msgs()[0];
  CHECK_EQ(p.v[P_REF_SEQ], 20);
  CHECK_EQ(p.v[P_VERSION], 5);
  CHECK_EQ(p.v[P_RADIUS_LEFT], 16210);
  CHECK_EQ(p.v[P_RADIUS_RIGHT], 16270);
  CHECK_EQ(p.v[P_HALF_WHEELBASE], 42950);
  CHECK_EQ(p.v[P_COUNTS_MILLI], 358331);
  CHECK_EQ(f.rig.fw.params().half_wheelbase_um, 42950);
  const uint32_t w1 = f.ee.total_writes();
  CHECK(w1 > w0);
  // the same set again: answered, nothing written
  f.rig.send(mk(T_PARAMS_SET, 21, {5, 16210, 16270, 42950, 358331}));
  CHECK_EQ(f.ee.total_writes(), w1);
  // out of bounds: refused, nothing written, old set kept
  f.log.clear();
  f.rig.send(mk(T_PARAMS_SET, 22, {6, 9000, 16000, 42700, 358331}));
  f.rig.send(mk(T_PARAMS_SET, 23, {6, 16000, 19001, 42700, 358331}));
  f.rig.send(mk(T_PARAMS_SET, 24, {6, 16000, 16000, 61000, 358331}));
  f.rig.send(mk(T_PARAMS_SET, 25, {6, 16000, 16000, 42700, 99000}));
  CHECK_EQ(shape(f.msgs()), "Error(3)");
  CHECK_EQ(of_type(f.msgs(), T_ERROR).size(), 4u);
  CHECK_EQ(f.msgs()[0].v[ERR_REF_SEQ], 22);
  CHECK_EQ(f.ee.total_writes(), w1);
  CHECK_EQ(f.rig.fw.params().version, 5u);
  // survives a reboot
  f.log.clear();
  f.rig.boot();
  CHECK_EQ(shape(f.msgs()), "Hello");
  CHECK_EQ(f.msgs()[0].v[HELLO_PARAMS_VERSION], 5);
  CHECK_EQ(f.msgs()[0].v[HELLO_RADIUS_LEFT], 16210);
}

TEST(params_set_with_failing_eeprom_is_an_eeprom_error) {
  Fixture f;
  f.ee.stuck = true;
  f.log.clear();
  f.rig.send(mk(T_PARAMS_SET, 30, {7, 16210, 16270, 42950, 358331}));
  CHECK_EQ(shape(f.msgs()), "Error(4)");
  CHECK_EQ(f.rig.fw.params().version, 0u);  // still running the old set
}

TEST(set_id_stored_and_reported) {
  Fixture f;
  f.log.clear();
  Message m = mk(T_SET_ID, 40);
  std::strcpy(m.text[0], "A-07_x");
  f.rig.send(m);
  CHECK_EQ(shape(f.msgs()), "Ack");
  CHECK_EQ(f.msgs()[0].v[ACK_REF_SEQ], 40);
  CHECK_EQ(std::string(f.rig.fw.robot_id()), "A-07_x");
  f.log.clear();
  f.rig.boot();
  CHECK_EQ(std::string(f.msgs()[0].text[1]), "A-07_x");
  CHECK_EQ(f.msgs()[0].v[HELLO_COUNTS_MILLI], 358300);  // params untouched
}

// ------------------------------------------------------------------------------ procedures
TEST(circuit_ccw_full_run) {
  plant::Body body;
  body.radius_left = 16.21;
  body.radius_right = 16.27;
  body.half_wheelbase = 42.95;
  Fixture f(circuit(), body);
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(50, 7, PROC_CIRCUIT, DIR_CCW));
  CHECK_EQ(f.rig.fw.state(), ST_RUNNING);
  const int steps = f.rig.run_until_idle(120000);
  CHECK(steps < 6000);
  CHECK_EQ(shape(f.msgs()),
           "Accept Event(run_start) Segment(0) Event(segment_end) Segment(1) "
           "Event(segment_end) Segment(2) Event(segment_end) Result(0) Event(run_end)");
  check_seqs(f.msgs());
  const std::vector<Message> segs = of_type(f.msgs(), T_SEGMENT);
  CHECK_EQ(segs.size(), 3u);
  const double C = body.counts_per_rev;
  if (segs.size() == 3) {
    CHECK_EQ(segs[0].v[SEG_KIND], SEG_STRAIGHT);
    CHECK_EQ(segs[1].v[SEG_KIND], SEG_TURN);
    CHECK_EQ(segs[2].v[SEG_KIND], SEG_STRAIGHT);
    for (int k = 0; k < 3; ++k) CHECK_EQ(segs[k].v[SEG_RUN_ID], 7);
    // the seed's eq. 2 recovers the true radii from the first straight
    for (int k : {0, 2}) {
      const double rl = C * 500.0 / (2 * PI * segs[k].v[SEG_DELTA_LEFT]);
      const double rr = C * 500.0 / (2 * PI * segs[k].v[SEG_DELTA_RIGHT]);
      std::printf("    segment %d: R_l %.3f R_r %.3f (true %.3f %.3f), %d ms\n", k, rl, rr,
                  body.radius_left, body.radius_right, segs[k].v[SEG_DURATION]);
      if (k == 0) {
        CHECK_NEAR(rl, body.radius_left, 0.05);
        CHECK_NEAR(rr, body.radius_right, 0.05);
      }
      // Segment 2 is not a pure straight: its first crossing (T2, the arc's end) is sensed 38 mm
      // ahead of the axle, so the axle still has ~0.36 rad of arc to go (see the report).
      CHECK_NEAR(0.5 * (rl + rr), 0.5 * (body.radius_left + body.radius_right), k ? 0.4 : 0.05);
      CHECK_NEAR(segs[k].v[SEG_DURATION], 500.0 / 70.0 * 1000.0, 300.0);
    }
    // the turn: a left turn of a little less than 180 degrees between the crossings (the sensor
    // row is 38 mm ahead of the axle, so the axle lags the ticks by ~0.25 rad on the arc)
    const double el = segs[1].v[SEG_DELTA_LEFT], er = segs[1].v[SEG_DELTA_RIGHT];
    const double turned =
        2 * PI * (er * body.radius_right - el * body.radius_left) / C / (2 * body.half_wheelbase);
    std::printf("    segment 1: turned %.3f rad\n", turned);
    CHECK(turned > 0.8 * PI && turned < 1.05 * PI);
  }
  // ticks: events carry the counts; every crossing's first edge starts a new section
  const std::vector<Message> ticks = of_type(f.msgs(), T_EVENT, EV_TICK);
  CHECK(ticks.size() >= 4 && ticks.size() <= 8);
  for (const Message& t : ticks) CHECK(t.v[EV_ARG] >= 1 && t.v[EV_ARG] <= 3);
  // telemetry every 100 ms while running
  const std::vector<Message> tm = of_type(f.msgs(), T_TELEMETRY);
  CHECK(tm.size() > 200);
  for (size_t i = 1; i < tm.size(); ++i) CHECK_EQ(tm[i].v[TM_T] - tm[i - 1].v[TM_T], 100);
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_EQ(res.v[RES_N_SEGMENTS], 3);
  CHECK_EQ(res.v[RES_PROCEDURE], PROC_CIRCUIT);
  CHECK_EQ(res.v[RES_DISTANCE], 0);
  CHECK_NEAR(res.v[RES_THETA] / 1e6, PI, 0.3);  // turned about half a turn left
  // the robot ends on the upper straight, stopped
  CHECK_NEAR(f.rig.bot.y(), 300.0, 15.0);
  CHECK(f.rig.bot.x() < 60.0);  // stopped just past the last tick (sensed 38 mm ahead)
  CHECK_EQ(f.rig.last.motor_left, 0);
  CHECK_EQ(f.rig.last.motor_right, 0);
}

TEST(circuit_cw_turns_right) {
  Fixture f(circuit());
  f.rig.bot.place(-150.0, 300.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(51, 8, PROC_CIRCUIT, DIR_CW, 1, 70, 500, 0));
  f.rig.run_until_idle(120000);
  CHECK_EQ(shape(f.msgs()),
           "Accept Event(run_start) Segment(0) Event(segment_end) Segment(1) "
           "Event(segment_end) Segment(2) Event(segment_end) Result(0) Event(run_end)");
  CHECK(of_type(f.msgs(), T_TELEMETRY).empty());  // telemetry_period_ms = 0
  const std::vector<Message> segs = of_type(f.msgs(), T_SEGMENT);
  if (segs.size() == 3) CHECK(segs[1].v[SEG_DELTA_LEFT] > segs[1].v[SEG_DELTA_RIGHT]);
  CHECK_NEAR(of_type(f.msgs(), T_RESULT)[0].v[RES_THETA] / 1e6, -PI, 0.3);
}

TEST(linear_reports_odometric_distance) {
  plant::Body body;
  body.radius_left = body.radius_right = 16.25;  // a robot with larger wheels than the datasheet
  Fixture f(strip(), body);
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(60, 70000, PROC_LINEAR, DIR_CCW, 1, 70, 500, 0));
  f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()),
           "Accept Event(run_start) Segment(0) Event(segment_end) Result(0) Event(run_end)");
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_EQ(res.v[RES_RUN_ID], 70000);
  CHECK_EQ(res.v[RES_N_SEGMENTS], 1);
  // D = pi (R_l de_l + R_r de_r) / C with the datasheet radius: 500 mm x 16 / 16.25 = 492.3 mm
  CHECK_NEAR(res.v[RES_DISTANCE] / 1000.0, 500.0 * 16.0 / 16.25, 1.0);
  const Message seg = of_type(f.msgs(), T_SEGMENT)[0];
  const double d = PI * (16.0 * seg.v[SEG_DELTA_LEFT] + 16.0 * seg.v[SEG_DELTA_RIGHT]) / 358.3;
  CHECK_NEAR(res.v[RES_DISTANCE] / 1000.0, d, 0.01);
  CHECK_NEAR(res.v[RES_Y] / 1000.0, 0.0, 10.0);
}

TEST(a_run_across_the_millis_wrap_runs_to_the_end) {
  // millis() is a uint32: after 49.7 days it wraps to 0. Robot time 3 s before the wrap, then
  // an 8 s run: no early timeout, telemetry every 100 ms throughout, every t_ms the wire's u32.
  Fixture f(strip());
  f.rig.now_ms = 1000u - 3000u;  // boot at 1000: time since boot 2^32 - 3000 ms
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(61, 70001, PROC_LINEAR, DIR_CCW, 1, 70, 500, 100));
  f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()),
           "Accept Event(run_start) Segment(0) Event(segment_end) Result(0) Event(run_end)");
  const std::vector<Message> tm = of_type(f.msgs(), T_TELEMETRY);
  CHECK(tm.size() > 60);
  int wraps = 0;
  for (size_t i = 1; i < tm.size(); ++i) {
    CHECK_EQ(tm[i].u(TM_T) - tm[i - 1].u(TM_T), 100u);
    wraps += tm[i].u(TM_T) < tm[i - 1].u(TM_T);
  }
  CHECK_EQ(wraps, 1);
  const Message start = of_type(f.msgs(), T_EVENT, EV_RUN_START)[0];
  CHECK(start.u(EV_T) > 0xFFFFFFFFu - 3000u);
  CHECK_NEAR(of_type(f.msgs(), T_SEGMENT)[0].v[SEG_DURATION], 500.0 / 70.0 * 1000.0, 300.0);
}

TEST(linear_with_laps_is_rejected) {
  Fixture f(strip());
  f.log.clear();
  f.rig.send(run_msg(61, 9, PROC_LINEAR, DIR_CCW, 2));
  CHECK_EQ(shape(f.msgs()), "Reject(2)");
  CHECK_EQ(f.rig.fw.state(), ST_IDLE);
}

TEST(umbmark_ccw_two_laps_returns_to_origin) {
  Fixture f;
  f.rig.bot.place(0.0, 0.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(70, 11, PROC_UMBMARK, DIR_CCW, 2, 70, 500, 0));
  const int steps = f.rig.run_until_idle(300000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_EQ(res.v[RES_N_SEGMENTS], 0);
  // the robot believes it is back at its origin, facing its start heading after 2 laps
  CHECK_NEAR(res.v[RES_X] / 1000.0, 0.0, 2.0);
  CHECK_NEAR(res.v[RES_Y] / 1000.0, 0.0, 2.0);
  // (the wheel PID brakes the end of the last turn a few counts back: 1 count = 3.3 mrad)
  CHECK_NEAR(res.v[RES_THETA] / 1e6, 4 * PI, 0.03);
  // and with a true body equal to its parameters it really is (counts quantisation only)
  CHECK_NEAR(f.rig.bot.x(), 0.0, 5.0);
  CHECK_NEAR(f.rig.bot.y(), 0.0, 5.0);
  CHECK_NEAR(std::remainder(f.rig.bot.theta(), 2 * PI), 0.0, 0.02);
  CHECK(steps * 10 > 8 * 500 / 70 * 1000);  // it drove eight sides
}

TEST(umbmark_cw_turns_right) {
  Fixture f;
  f.log.clear();
  f.rig.send(run_msg(71, 12, PROC_UMBMARK, DIR_CW, 1, 100, 300, 0));
  f.rig.run_until_idle(200000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_NEAR(res.v[RES_THETA] / 1e6, -2 * PI, 0.03);
  // the first corner is (300, 0), then (300, -300): the robot went below the x axis
  CHECK_NEAR(f.rig.bot.x(), 0.0, 5.0);
  CHECK_NEAR(f.rig.bot.y(), 0.0, 5.0);
}

TEST(umbmark_with_a_wide_robot_turns_short) {
  plant::Body body;
  body.half_wheelbase = 43.56;  // the seed's levered robot: its firmware thinks 42.7
  Fixture f(plant::Track(), body);
  f.rig.send(run_msg(72, 13, PROC_UMBMARK, DIR_CCW, 1, 70, 500, 0));
  f.rig.run_until_idle(200000);
  // every odometric 90 degrees is 90 x 42.7 / 43.56 degrees: 4 turns fall short by ~7 degrees
  CHECK_NEAR(std::remainder(f.rig.bot.theta(), 2 * PI), 2 * PI * (42.7 / 43.56 - 1.0), 0.02);
}

plant::Track target() {
  plant::Track t;
  t.kind = plant::Track::TARGET;
  return t;
}

TEST(umbmark_target_reports_both_fixes_at_the_target_speed) {
  Fixture f(target());
  f.rig.bot.place(0.0, 2.0, 0.01);  // at S, a little off
  f.log.clear();
  f.rig.send(run_msg(73, 14, PROC_UMBMARK_TARGET, DIR_CW, 1, 70, 500, 0));
  f.rig.run_until_idle(300000);
  CHECK_EQ(shape(f.msgs()),
           "Accept Event(run_start) Crossing(0) Crossing(1) Result(0) Event(run_end)");
  const std::vector<Message> xs = of_type(f.msgs(), T_CROSSING);
  CHECK_EQ(xs.size(), 30u);
  for (int fix = 0; fix < 2; ++fix) {
    int seen[5][3] = {};
    for (size_t i = 0; i < 15; ++i) {
      const Message& m = xs[15 * fix + i];
      CHECK_EQ(m.v[CR_RUN_ID], 14);
      CHECK_EQ(m.v[CR_FIX], fix);
      CHECK(m.v[CR_LINE] < 3 && m.v[CR_SENSOR] < 5);
      if (m.v[CR_LINE] < 3 && m.v[CR_SENSOR] < 5) ++seen[m.v[CR_SENSOR]][m.v[CR_LINE]];
    }
    for (int j = 0; j < 5; ++j)
      for (int k = 0; k < 3; ++k) CHECK_EQ(seen[j][k], 1);
  }
  // the centre sensor's L0 to L2 edges: 200 mm of wheel travel (true body = parameters)
  const double k_mm = 2 * PI * 16.0 / 358.3;
  for (int fix = 0; fix < 2; ++fix) {
    std::vector<Message> dn3;
    for (const Message& m : xs)
      if (m.v[CR_FIX] == fix && m.v[CR_SENSOR] == 2) dn3.push_back(m);
    CHECK_EQ(dn3.size(), 3u);
    const double d = 0.5 * k_mm * ((dn3[2].v[CR_COUNTS_LEFT] - dn3[0].v[CR_COUNTS_LEFT]) +
                                   (dn3[2].v[CR_COUNTS_RIGHT] - dn3[0].v[CR_COUNTS_RIGHT]));
    CHECK_NEAR(d, 200.0, 2.0);
  }
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_EQ(res.v[RES_PROCEDURE], PROC_UMBMARK_TARGET);
  CHECK_NEAR(res.v[RES_THETA] / 1e6, -2 * PI, 0.03);
  // stopped just past the last line's leading edge (470.5 mm), the sensors 38 mm ahead
  CHECK_NEAR(f.rig.bot.x(), 470.5 - 38.0, 5.0);
}

TEST(umbmark_target_crosses_slowly) {
  Fixture f(target());
  f.log.clear();
  f.rig.send(run_msg(74, 15, PROC_UMBMARK_TARGET, DIR_CCW, 1, 70, 500, 0));
  double fastest_on_target = 0.0, fastest = 0.0;
  for (int i = 0; i < 2500; ++i) {  // leg 1 and its corner stop
    const double x0 = f.rig.bot.x();
    f.rig.step();
    const double v = (f.rig.bot.x() - x0) / 0.01;
    if (x0 > 200.0 && x0 < 495.0 && v > fastest_on_target) fastest_on_target = v;
    if (v > fastest) fastest = v;
  }
  CHECK(fastest > 65.0);  // the run's speed elsewhere on leg 1 (the wheel PID overshoots a little)
  CHECK_NEAR(fastest_on_target, 30.0, 1.5);
}

TEST(umbmark_target_without_the_target_gives_up_the_search) {
  Fixture f;  // blank floor
  f.log.clear();
  f.rig.send(run_msg(75, 16, PROC_UMBMARK_TARGET, DIR_CCW, 1, 70, 500, 0));
  f.rig.run_until_idle(300000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(1) Event(run_abort)");
  CHECK_EQ(f.msgs().back().v[EV_ARG], AB_TARGET_NOT_FOUND);
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_NEAR(res.v[RES_X] / 1000.0, SEARCH_MAX_MM, 5.0);
  CHECK_NEAR(f.rig.bot.x(), SEARCH_MAX_MM, 10.0);
}

TEST(umbmark_target_needs_the_target_within_leg_1) {
  Fixture f(target());
  f.log.clear();
  f.rig.send(run_msg(76, 17, PROC_UMBMARK_TARGET, DIR_CCW, 1, 70, TARGET_MIN_SIDE_MM - 1, 0));
  f.rig.step();
  CHECK_EQ(shape(f.msgs()), "Reject(2)");
  CHECK_EQ(f.rig.fw.state(), ST_IDLE);
  f.rig.send(run_msg(77, 18, PROC_UMBMARK_TARGET, DIR_CCW, 2, 70, TARGET_MIN_SIDE_MM, 0));
  CHECK_EQ(f.rig.fw.state(), ST_RUNNING);  // laps are allowed, as for umbmark
}

// ----------------------------------------------------------------------------- turn_around
Message move_msg(uint16_t seq, uint32_t run_id, int turn, int distance, int final_turn,
                 int speed = 70, int telemetry = 0, int button = 0) {
  return mk(T_MOVE, seq, {run_id, turn, distance, final_turn, speed, telemetry, button});
}

// The heading wrapped to (-pi, pi].
double wrap(double a) { return std::remainder(a, 2 * PI); }

TEST(turn_around_follows_to_the_line_end_and_turns_left) {
  Fixture f(strip());  // the strip's line runs from x = -200 to 700, ticks at 0 and 500
  f.rig.bot.place(-150.0, 1.0, 0.02);
  f.log.clear();
  f.rig.send(run_msg(160, 101, PROC_TURN_AROUND, DIR_CCW, 1, 70, 1500, 100));
  const int steps = f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  CHECK(of_type(f.msgs(), T_EVENT, EV_TICK).empty());  // ticks crossed without events
  CHECK(of_type(f.msgs(), T_SEGMENT).empty());
  CHECK(of_type(f.msgs(), T_TELEMETRY).size() > 100);
  check_seqs(f.msgs());
  // the line ends at x = 700 under the sensors (38 mm ahead): the axle is there 38 mm earlier,
  // then 500 ms at 70 mm/s until the line counts as ended, then 12 mm of braking
  const double stop_x = 700.0 - 38.0 + 35.0 + 12.25;
  std::printf("    stopped at x %.1f y %.1f theta %.4f after %d ms\n", f.rig.bot.x(),
              f.rig.bot.y(), f.rig.bot.theta(), steps * 10);
  CHECK_NEAR(f.rig.bot.x(), stop_x, 6.0);
  CHECK_NEAR(f.rig.bot.y(), 0.0, 3.0);
  CHECK_NEAR(f.rig.bot.theta(), PI, 0.03);  // turned left by half a turn, on the spot
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_EQ(res.v[RES_PROCEDURE], PROC_TURN_AROUND);
  CHECK_EQ(res.v[RES_N_SEGMENTS], 0);
  CHECK_EQ(res.v[RES_DISTANCE], 0);
  // the pose relative to the run's start (its heading 0.02 rad left of the plant's x axis)
  CHECK_NEAR(res.v[RES_X] / 1000.0, (stop_x + 150.0) * std::cos(0.02), 6.0);
  CHECK_NEAR(res.v[RES_THETA] / 1e6, PI - 0.02, 0.03);
  CHECK_EQ(f.rig.last.motor_left, 0);
  CHECK_EQ(f.rig.last.motor_right, 0);
  // (1.2 s lead + 12.3 s on the line, stop, half a turn in ~3.5 s, settles)
  CHECK(steps * 10 > 15000 && steps * 10 < 19000);
}

TEST(turn_around_cw_turns_right) {
  Fixture f(strip());
  f.rig.bot.place(300.0, 0.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(161, 102, PROC_TURN_AROUND, DIR_CW, 1, 100, 1000, 0));
  f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  CHECK_NEAR(f.rig.bot.theta(), -PI, 0.03);
  CHECK_NEAR(of_type(f.msgs(), T_RESULT)[0].v[RES_THETA] / 1e6, -PI, 0.03);
  // at 100 mm/s: 50 mm after the line's end, then 25 mm of braking
  CHECK_NEAR(f.rig.bot.x(), 700.0 - 38.0 + 50.0 + 25.0, 8.0);
}

TEST(turn_around_without_the_line_is_line_lost_at_once) {
  Fixture f(strip());
  f.rig.bot.place(-150.0, 40.0, 0.0);  // beside the line
  f.log.clear();
  f.rig.send(run_msg(162, 103, PROC_TURN_AROUND, DIR_CCW, 1, 70, 1000, 0));
  const int steps = f.rig.run_until_idle(10000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(1) Event(run_abort)");
  CHECK_EQ(f.msgs().back().v[EV_ARG], AB_LINE_LOST);
  CHECK_EQ(steps, 1);  // the first sample
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_EQ(res.v[RES_PROCEDURE], PROC_TURN_AROUND);
}

TEST(turn_around_gives_up_after_size_mm_of_line) {
  Fixture f(strip());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(163, 104, PROC_TURN_AROUND, DIR_CCW, 1, 70, 300, 0));
  f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(1) Event(run_abort)");
  CHECK_EQ(f.msgs().back().v[EV_ARG], AB_LINE_END_NOT_FOUND);
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_NEAR(res.v[RES_X] / 1000.0, 300.0, 1.0);  // the moment its travel passed 300 mm
  CHECK_NEAR(f.rig.bot.x(), 150.0, 3.0);
  CHECK_NEAR(f.rig.bot.theta(), 0.0, 0.02);  // no turn
}

TEST(turn_around_needs_its_line_end_within_size_mm) {
  // The sensors leave the line after 812 mm of travel (x = -150 .. 662 under them); the end
  // counts 500 ms later, at about 847 mm: size_mm must cover that (the contract's "line end"
  // is the line-lost condition), 840 does not.
  Fixture f(strip());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(164, 105, PROC_TURN_AROUND, DIR_CCW, 1, 70, 855, 0));
  f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  Fixture g(strip());
  g.rig.bot.place(-150.0, 0.0, 0.0);
  g.log.clear();
  g.rig.send(run_msg(165, 106, PROC_TURN_AROUND, DIR_CCW, 1, 70, 840, 0));
  g.rig.run_until_idle(60000);
  CHECK_EQ(shape(g.msgs()), "Accept Event(run_start) Result(1) Event(run_abort)");
  CHECK_EQ(g.msgs().back().v[EV_ARG], AB_LINE_END_NOT_FOUND);
  CHECK_NEAR(g.rig.bot.x(), 690.0, 3.0);  // off the line since x = 662
}

TEST(turn_around_ignores_laps) {
  // laps mean nothing to a turn_around (as to the simulator's model): accepted, one run
  Fixture f(strip());
  f.rig.bot.place(300.0, 0.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(166, 107, PROC_TURN_AROUND, DIR_CCW, 3, 70, 1000, 0));
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start)");
  f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  CHECK_NEAR(f.rig.bot.theta(), PI, 0.03);  // half a turn, once
}

TEST(calibration_chain_ccw_turn_around_cw) {
  // The hands-off chain on the circuit: a ccw circuit ends on the upper straight heading -x;
  // turn_around (ccw) follows it to its end at x = -200 and turns: a cw circuit from there.
  Fixture f(circuit());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  const std::string circuit_shape =
      "Accept Event(run_start) Segment(0) Event(segment_end) Segment(1) Event(segment_end) "
      "Segment(2) Event(segment_end) Result(0) Event(run_end)";
  f.log.clear();
  f.rig.send(run_msg(170, 110, PROC_CIRCUIT, DIR_CCW, 1, 70, 500, 0));
  f.rig.run_until_idle(120000);
  CHECK_EQ(shape(f.msgs()), circuit_shape);
  f.log.clear();
  f.rig.send(run_msg(171, 111, PROC_TURN_AROUND, DIR_CCW, 1, 70, 500, 0));
  f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  CHECK(of_type(f.msgs(), T_EVENT, EV_TICK).empty());  // it crossed T3 without an event
  std::printf("    turned around at x %.1f y %.1f theta %.3f\n", f.rig.bot.x(), f.rig.bot.y(),
              wrap(f.rig.bot.theta()));
  CHECK_NEAR(f.rig.bot.y(), 300.0, 5.0);
  CHECK_NEAR(f.rig.bot.x(), -200.0 + 38.0 - 35.0 - 12.25, 8.0);
  CHECK_NEAR(wrap(f.rig.bot.theta()), 0.0, 0.05);  // facing +x: the cw circuit's start
  f.log.clear();
  f.rig.send(run_msg(172, 112, PROC_CIRCUIT, DIR_CW, 1, 70, 500, 0));
  f.rig.run_until_idle(120000);
  CHECK_EQ(shape(f.msgs()), circuit_shape);
  const std::vector<Message> segs = of_type(f.msgs(), T_SEGMENT);
  if (segs.size() == 3) CHECK(segs[1].v[SEG_DELTA_LEFT] > segs[1].v[SEG_DELTA_RIGHT]);  // right
}

// ------------------------------------------------------------------------------------ Move
TEST(move_turns_drives_and_turns) {
  Fixture f;  // blank floor: odometry only
  f.rig.bot.place(100.0, 50.0, 0.3);
  f.log.clear();
  f.rig.send(move_msg(180, 120, 9000, 300, -4500, 70, 100));
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start)");
  const int steps = f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  CHECK_EQ(f.msgs()[0].v[ACCEPT_RUN_ID], 120);
  check_seqs(f.msgs());
  CHECK(of_type(f.msgs(), T_TELEMETRY).size() > 50);
  // a quarter turn left, 300 mm along the start heading + 90 deg, an eighth of a turn right
  const double h1 = 0.3 + PI / 2;
  std::printf("    at x %.2f y %.2f theta %.4f after %d ms\n", f.rig.bot.x(), f.rig.bot.y(),
              f.rig.bot.theta(), steps * 10);
  CHECK_NEAR(f.rig.bot.x(), 100.0 + 300.0 * std::cos(h1), 3.0);
  CHECK_NEAR(f.rig.bot.y(), 50.0 + 300.0 * std::sin(h1), 3.0);
  CHECK_NEAR(f.rig.bot.theta(), 0.3 + PI / 4, 0.02);
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_EQ(res.v[RES_RUN_ID], 120);
  CHECK_EQ(res.v[RES_PROCEDURE], PROC_MOVE);
  CHECK_EQ(res.v[RES_STATUS], RS_OK);
  CHECK_EQ(res.v[RES_N_SEGMENTS], 0);
  // the odometry relative to the move's start: (0, 300), a net eighth of a turn left
  CHECK_NEAR(res.v[RES_X] / 1000.0, 0.0, 2.0);
  CHECK_NEAR(res.v[RES_Y] / 1000.0, 300.0, 1.0);
  CHECK_NEAR(res.v[RES_THETA] / 1e6, PI / 4, 0.01);
  CHECK_EQ(f.rig.last.motor_left, 0);
  CHECK_EQ(f.rig.last.motor_right, 0);
}

TEST(move_straight_is_a_umbmark_leg) {
  Fixture f;
  f.log.clear();
  f.rig.send(move_msg(181, 121, 0, 400, 0, 100));
  double fastest = 0.0, turned = 0.0;
  int moving = 0;
  for (int i = 0; i < 1000 && f.rig.fw.state() != ST_IDLE; ++i) {
    const double x0 = f.rig.bot.x(), th0 = f.rig.bot.theta();
    f.rig.step();
    const double v = (f.rig.bot.x() - x0) / 0.01;
    if (v > fastest) fastest = v;
    if (v > 1.0) ++moving;
    turned = std::max(turned, std::fabs(f.rig.bot.theta() - th0));
  }
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  CHECK_NEAR(fastest, 100.0, 5.0);  // the Move's speed
  CHECK(turned < 0.002);  // no turn on the spot: both turns are zero
  // a trapezoid at 200 mm/s^2: 0.5 s up, 3.5 s at 100 mm/s, 0.5 s down
  CHECK_NEAR(moving * 10, 4500, 200);
  CHECK_NEAR(f.rig.bot.x(), 400.0, 1.5);
  CHECK_NEAR(f.rig.bot.y(), 0.0, 1.0);
  CHECK_NEAR(of_type(f.msgs(), T_RESULT)[0].v[RES_X] / 1000.0, 400.0, 0.5);
}

TEST(move_turns_only_and_nothing) {
  Fixture f;
  f.log.clear();
  f.rig.send(move_msg(182, 122, -18000, 0, 0));  // half a turn right, on the spot
  f.rig.run_until_idle(30000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  CHECK_NEAR(f.rig.bot.theta(), -PI, 0.02);
  CHECK_NEAR(f.rig.bot.x(), 0.0, 1.0);
  CHECK_NEAR(f.rig.bot.y(), 0.0, 1.0);
  f.log.clear();
  f.rig.send(move_msg(183, 123, 0, 0, 4500));  // the final turn alone
  f.rig.run_until_idle(30000);
  CHECK_NEAR(wrap(f.rig.bot.theta() + PI), PI / 4, 0.02);
  CHECK_NEAR(of_type(f.msgs(), T_RESULT)[0].v[RES_THETA] / 1e6, PI / 4, 0.01);
  // a move of nothing: Result at once, in the period it starts
  f.log.clear();
  f.rig.send(move_msg(184, 124, 0, 0, 0));
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(0) Event(run_end)");
  CHECK_EQ(f.rig.fw.state(), ST_IDLE);
  const Message res = of_type(f.msgs(), T_RESULT)[0];
  CHECK_EQ(res.v[RES_PROCEDURE], PROC_MOVE);
  CHECK_EQ(res.v[RES_X], 0);
  CHECK_EQ(res.v[RES_THETA], 0);
}

TEST(move_is_accepted_and_refused_like_a_run) {
  Fixture f;
  f.log.clear();
  f.rig.send(run_msg(190, 130, PROC_MOVE, DIR_CCW));  // a move comes as a Move
  CHECK_EQ(shape(f.msgs()), "Reject(2)");
  CHECK_EQ(f.msgs()[0].v[REJECT_REF_SEQ], 190);
  f.log.clear();
  f.rig.send(move_msg(191, 131, 9000, 200, 0, 70, 0, 1));  // start on button
  CHECK_EQ(shape(f.msgs()), "Accept Event(waiting_button)");
  f.log.clear();
  f.rig.send(move_msg(192, 131, 9000, 200, 0, 70, 0, 1));  // retransmitted
  f.rig.send(move_msg(193, 132, 0, 100, 0));               // another while busy
  f.rig.send(run_msg(194, 133, PROC_UMBMARK, DIR_CCW));
  CHECK_EQ(shape(f.msgs()), "Accept Reject(1)");
  CHECK_EQ(f.msgs()[0].v[ACCEPT_REF_SEQ], 192);
  CHECK_EQ(of_type(f.msgs(), T_REJECT).size(), 2u);
  f.rig.button = true;
  for (int i = 0; i < 5; ++i) f.rig.step();
  f.rig.button = false;
  f.log.clear();
  f.rig.run_until_idle(30000);
  CHECK_EQ(shape(f.msgs()), "Event(run_start) Result(0) Event(run_end)");
  CHECK_NEAR(f.rig.bot.y(), 200.0, 3.0);
  // Stop aborts a move
  f.rig.send(move_msg(195, 134, 0, 1000, 0));
  for (int i = 0; i < 200; ++i) f.rig.step();
  f.log.clear();
  f.rig.send(mk(T_STOP, 196));
  CHECK_EQ(shape(f.msgs()), "Ack Result(1) Event(run_abort)");
  CHECK_EQ(f.msgs()[1].v[RES_PROCEDURE], PROC_MOVE);
  CHECK_EQ(f.msgs()[2].v[EV_ARG], AB_STOP);
}

TEST(move_out_of_range_fields_are_bad_frames) {
  Fixture f;
  f.log.clear();
  Message m = move_msg(200, 140, 18001, 0, 0);
  f.rig.send(m);
  m = move_msg(201, 140, 0, 5001, 0);
  f.rig.send(m);
  m = move_msg(202, 140, 0, 0, -18001);
  f.rig.send(m);
  m = move_msg(203, 140, 0, 100, 0, 9);
  f.rig.send(m);
  CHECK_EQ(shape(f.msgs()), "Error(1)");
  CHECK_EQ(of_type(f.msgs(), T_ERROR).size(), 4u);
  CHECK_EQ(f.rig.fw.state(), ST_IDLE);
  f.log.clear();
  f.rig.send(move_msg(204, 141, -18000, 5000, 18000, 1000, 60000, 1));  // the edges
  CHECK_EQ(shape(f.msgs()), "Accept Event(waiting_button)");
}

TEST(stop_aborts_a_run) {
  Fixture f(circuit());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.rig.send(run_msg(80, 21, PROC_CIRCUIT, DIR_CCW));
  for (int i = 0; i < 300; ++i) f.rig.step();
  f.log.clear();
  f.rig.send(mk(T_STOP, 81));
  CHECK_EQ(shape(f.msgs()), "Ack Result(1) Event(run_abort)");
  CHECK_EQ(f.msgs()[0].v[ACK_REF_SEQ], 81);
  CHECK_EQ(f.msgs()[2].v[EV_ARG], AB_STOP);
  CHECK_EQ(f.msgs()[2].v[EV_RUN_ID], 21);
  CHECK_EQ(f.msgs()[1].v[RES_STATUS], RS_ABORTED);
  CHECK_EQ(f.rig.fw.state(), ST_IDLE);
  f.rig.step();
  CHECK_EQ(f.rig.last.motor_left, 0);
  CHECK_EQ(f.rig.last.motor_right, 0);
  // Stop when idle: acknowledged, nothing else
  f.log.clear();
  f.rig.send(mk(T_STOP, 82));
  CHECK_EQ(shape(f.msgs()), "Ack");
}

TEST(busy_robot_rejects_run_and_params) {
  Fixture f(circuit());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.rig.send(run_msg(90, 31, PROC_CIRCUIT, DIR_CCW));
  f.rig.step();
  f.log.clear();
  f.rig.send(run_msg(91, 32, PROC_LINEAR, DIR_CCW));
  f.rig.send(mk(T_PARAMS_SET, 92, {5, 16210, 16270, 42950, 358331}));
  CHECK_EQ(shape(f.msgs()), "Reject(1) Error(5)");
  CHECK_EQ(f.msgs()[0].v[REJECT_REF_SEQ], 91);
  CHECK_EQ(f.msgs()[1].v[ERR_REF_SEQ], 92);
  f.log.clear();
  f.rig.send(mk(T_HELLO_REQ, 93, {1}));
  CHECK_EQ(f.msgs()[0].v[HELLO_STATE], ST_RUNNING);
}

TEST(retransmitted_run_is_accepted_again_without_restart) {
  Fixture f(strip());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.rig.send(run_msg(95, 33, PROC_LINEAR, DIR_CCW, 1, 70, 500, 0));
  for (int i = 0; i < 100; ++i) f.rig.step();
  const float x = f.rig.fw.odometry().x();
  f.log.clear();
  f.rig.send(run_msg(96, 33, PROC_LINEAR, DIR_CCW, 1, 70, 500, 0));  // same run_id, new seq
  CHECK_EQ(shape(f.msgs()), "Accept");
  CHECK_EQ(f.msgs()[0].v[ACCEPT_REF_SEQ], 96);
  CHECK_EQ(f.msgs()[0].v[ACCEPT_RUN_ID], 33);
  CHECK_EQ(f.rig.fw.odometry().x(), x);  // not restarted
  CHECK_EQ(f.rig.fw.state(), ST_RUNNING);
  // while waiting for the button too
  Fixture g;
  g.rig.send(run_msg(97, 34, PROC_UMBMARK, DIR_CCW, 1, 70, 500, 0, 1));
  g.log.clear();
  g.rig.send(run_msg(98, 34, PROC_UMBMARK, DIR_CCW, 1, 70, 500, 0, 1));
  CHECK_EQ(shape(g.msgs()), "Accept");
  CHECK_EQ(g.rig.fw.state(), ST_WAITING_BUTTON);
}

TEST(line_lost_aborts) {
  Fixture f(circuit());
  f.rig.bot.place(-150.0, 120.0, 0.0);  // between the straights: no line under the sensors
  f.log.clear();
  f.rig.send(run_msg(100, 41, PROC_CIRCUIT, DIR_CCW));
  const int steps = f.rig.run_until_idle(10000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(1) Event(run_abort)");
  CHECK_EQ(of_type(f.msgs(), T_EVENT, EV_RUN_ABORT)[0].v[EV_ARG], AB_LINE_LOST);
  CHECK_EQ(steps, 51);  // aborted in the period 500 ms after the start
}

TEST(timeout_aborts_a_stuck_robot) {
  Fixture f(strip());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.rig.bot.blocked = true;  // on the line, but it cannot move
  f.log.clear();
  f.rig.send(run_msg(110, 51, PROC_LINEAR, DIR_CCW, 1, 70, 500, 0));
  const int steps = f.rig.run_until_idle(100000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(1) Event(run_abort)");
  CHECK_EQ(of_type(f.msgs(), T_EVENT, EV_RUN_ABORT)[0].v[EV_ARG], AB_TIMEOUT);
  // 3 x (500 + 400 mm) / 70 mm/s + 10 s = 48.57 s
  CHECK_NEAR(steps * 10, 48571, 25);
}

TEST(timeouts_of_the_transitions) {
  // three times the expected duration plus 10 s, as the model reckons it: turn_around its line
  // at v, its half turn (3.354 s) and 6 s; a move its turns (0.18631 ms per centidegree), its
  // straight at v and 2 s per part
  Fixture f(strip());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.rig.bot.blocked = true;
  f.log.clear();
  f.rig.send(run_msg(210, 150, PROC_TURN_AROUND, DIR_CCW, 1, 70, 500, 0));
  int steps = f.rig.run_until_idle(100000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(run_start) Result(1) Event(run_abort)");
  CHECK_EQ(f.msgs().back().v[EV_ARG], AB_TIMEOUT);
  CHECK_NEAR(steps * 10, 3 * (500000 / 70 + 9354) + 10000, 15);
  Fixture g;
  g.rig.bot.blocked = true;
  g.log.clear();
  g.rig.send(move_msg(211, 151, 9000, 300, 0, 100));
  steps = g.rig.run_until_idle(100000);
  CHECK_EQ(g.msgs().back().v[EV_ARG], AB_TIMEOUT);
  CHECK_NEAR(steps * 10, 3 * (3000 + 2000 + 2000 + 1677) + 10000, 15);
}

TEST(low_battery_aborts_with_power) {
  Fixture f(strip());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.rig.send(run_msg(120, 61, PROC_LINEAR, DIR_CCW, 1, 70, 500, 0));
  f.rig.battery_mv = 5200;
  for (int i = 0; i < 100; ++i) f.rig.step();
  CHECK_EQ(f.rig.fw.state(), ST_RUNNING);
  f.rig.battery_mv = 3000;
  f.log.clear();
  const int steps = f.rig.run_until_idle(5000);
  CHECK_EQ(shape(f.msgs()), "Result(1) Event(run_abort)");
  CHECK_EQ(of_type(f.msgs(), T_EVENT, EV_RUN_ABORT)[0].v[EV_ARG], AB_POWER);
  CHECK_EQ(steps, 100);
}

TEST(start_on_button_waits_for_a_press) {
  Fixture f(strip());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.log.clear();
  f.rig.send(run_msg(130, 71, PROC_LINEAR, DIR_CCW, 1, 70, 500, 0, 1));
  CHECK_EQ(shape(f.msgs()), "Accept Event(waiting_button)");
  CHECK_EQ(f.msgs()[1].v[EV_RUN_ID], 71);
  for (int i = 0; i < 100; ++i) f.rig.step();
  CHECK_EQ(f.rig.fw.state(), ST_WAITING_BUTTON);
  CHECK_EQ(f.rig.last.motor_left, 0);
  // a 20 ms bounce does not count; a 100 ms press starts the run on release
  f.rig.button = true;
  f.rig.step();
  f.rig.step();
  f.rig.button = false;
  f.rig.step();
  CHECK_EQ(f.rig.fw.state(), ST_WAITING_BUTTON);
  f.rig.button = true;
  for (int i = 0; i < 10; ++i) f.rig.step();
  CHECK_EQ(f.rig.fw.state(), ST_WAITING_BUTTON);
  f.rig.button = false;
  f.rig.step();
  CHECK_EQ(f.rig.fw.state(), ST_RUNNING);
  f.rig.run_until_idle(60000);
  CHECK_EQ(shape(f.msgs()), "Accept Event(waiting_button) Event(run_start) Segment(0) "
                            "Event(segment_end) Result(0) Event(run_end)");
}

TEST(stop_while_waiting_for_the_button) {
  Fixture f;
  f.rig.send(run_msg(140, 81, PROC_UMBMARK, DIR_CCW, 1, 70, 500, 100, 1));
  f.log.clear();
  f.rig.send(mk(T_STOP, 141));
  CHECK_EQ(shape(f.msgs()), "Ack Result(1) Event(run_abort)");
  CHECK_EQ(f.rig.fw.state(), ST_IDLE);
}

TEST(long_press_when_idle_requests_calibration) {
  Fixture f;
  CHECK(!f.rig.fw.take_calibrate_request());
  f.rig.button = true;
  for (int i = 0; i < 99; ++i) f.rig.step();
  CHECK(!f.rig.fw.take_calibrate_request());
  f.rig.step();
  f.rig.step();
  CHECK(f.rig.fw.take_calibrate_request());
  CHECK(!f.rig.fw.take_calibrate_request());
  f.rig.button = false;
  f.rig.step();
  CHECK_EQ(f.rig.fw.state(), ST_IDLE);
}

TEST(counts_are_cumulative_and_events_carry_them) {
  Fixture f(strip());
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.rig.send(run_msg(150, 91, PROC_LINEAR, DIR_CCW, 1, 70, 500, 50));
  f.rig.run_until_idle(60000);
  const std::vector<Message> ticks = of_type(f.msgs(), T_EVENT, EV_TICK);
  const std::vector<Message> seg = of_type(f.msgs(), T_SEGMENT);
  CHECK(ticks.size() >= 2);
  CHECK_EQ(seg.size(), 1u);
  if (ticks.size() >= 2 && seg.size() == 1) {
    // the segment spans the first edges of the two crossings
    const Message& first = ticks.front();
    const Message* second = nullptr;
    for (const Message& t : ticks)
      if (t.v[EV_COUNTS_LEFT] - first.v[EV_COUNTS_LEFT] > 100) {
        second = &t;
        break;
      }
    CHECK(second != nullptr);
    if (second) {
      CHECK_EQ(seg[0].v[SEG_DELTA_LEFT], second->v[EV_COUNTS_LEFT] - first.v[EV_COUNTS_LEFT]);
      CHECK_EQ(seg[0].v[SEG_DELTA_RIGHT], second->v[EV_COUNTS_RIGHT] - first.v[EV_COUNTS_RIGHT]);
      CHECK_EQ(static_cast<int32_t>(seg[0].v[SEG_DURATION]), second->v[EV_T] - first.v[EV_T]);
    }
  }
  // a second run continues the counts (cumulative since power-up)
  const int32_t end_l = of_type(f.msgs(), T_EVENT, EV_RUN_END)[0].v[EV_COUNTS_LEFT];
  CHECK(end_l > 1700);
  f.log.clear();
  f.rig.bot.place(-150.0, 0.0, 0.0);
  f.rig.send(run_msg(151, 92, PROC_LINEAR, DIR_CCW, 1, 70, 500, 0));
  CHECK(of_type(f.msgs(), T_EVENT, EV_RUN_START)[0].v[EV_COUNTS_LEFT] >= end_l);
}
