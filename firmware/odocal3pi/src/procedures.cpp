#include "procedures.h"

#include <math.h>
#include <string.h>

namespace odocal {

namespace {

const float HALF_PI_F = 1.57079632679490f;
const float PI_F = 3.14159265358979f;
const float DT = CONTROL_PERIOD_MS / 1000.0f;
const float NO_SLOW = 1e9f;  // slow_from of a leg without a slow stretch

float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }
// The pointer's value hidden from the optimiser: members are then reached by short
// displacements from it rather than by absolute addresses (far smaller code on the AVR).
template <class T>
T* opaque(T* p) {
  asm("" : "+r"(p));
  return p;
}

}  // namespace

Robot::Robot(EepromIo& eeprom, FrameSink& sink)
    : eeprom_io_(eeprom), store_(eeprom), sink_(sink), seq_(0), sent_(0), too_big_(0) {
  memset(id_, 0, sizeof(id_));
  memset(&s_, 0, sizeof(s_));
  stored_ = datasheet_params();
  idle();
  s_.speed = 70.0f;
  s_.crossing_end = -1.0f;
}

// ------------------------------------------------------------------- boot, EEPROM, sending
void Robot::boot(uint32_t now_ms, int32_t counts_left, int32_t counts_right) {
  s_.boot_ms = now_ms;
  s_.t_ms = 0;
  s_.c_off_l = counts_left;
  s_.c_off_r = counts_right;
  s_.c_prev_l = s_.c_prev_r = s_.counts_l = s_.counts_r = 0;
  seq_ = 0;
  idle();
  s_.v_meas[0] = s_.v_meas[1] = 0.0f;
  s_.edge_c[0] = s_.edge_c[1] = 0;
  s_.edge_t_us[0] = s_.edge_t_us[1] = now_ms * 1000u;
  odo_.reset();
  load_eeprom();
  send_hello();
}

void Robot::load_eeprom() {
  char id[ROBOT_ID_MAX + 1];
  Params p;
  if (store_.load(id, &p) == LOAD_OK) {
    memcpy(id_, id, sizeof(id_));
    stored_ = p;
  } else {
    if (!id_[0]) strcpy(id_, "unknown");
    stored_ = datasheet_params();
    send_error(0, EC_EEPROM);
  }
  apply_params();
  s_.display_dirty = true;
}

void Robot::apply_params() { odo_.set_params(stored_); }

void Robot::send(Message& m) {
  m.seq = seq_++;
  uint8_t frame[MAX_FRAME_BYTES];
  const uint8_t n = encode_frame(m, frame);
  if (n == 0) {
    ++too_big_;
    return;
  }
  ++sent_;
  sink_.send_frame(frame, n);
}

void Robot::send_reply(uint8_t type, uint16_t ref_seq, int32_t value) {
  // Error, Reject, Accept and Ack: ref_seq and (except Ack) one more field
  Message m;
  m.clear(type, 0);
  m.v[0] = ref_seq;
  m.v[1] = value;
  send(m);
}

void Robot::send_error(uint16_t ref_seq, uint8_t code) { send_reply(T_ERROR, ref_seq, code); }

void Robot::send_event(uint8_t kind, int32_t arg) {
  Message m;
  m.clear(T_EVENT, 0);
  m.v[EV_RUN_ID] = static_cast<int32_t>(s_.mode != ST_IDLE || kind == EV_RUN_END ||
                                                kind == EV_RUN_ABORT
                                            ? s_.run.run_id
                                            : 0u);
  m.v[EV_KIND] = kind;
  m.v[EV_T] = static_cast<int32_t>(s_.t_ms);
  m.v[EV_COUNTS_LEFT] = s_.counts_l;
  m.v[EV_COUNTS_RIGHT] = s_.counts_r;
  m.v[EV_ARG] = arg;
  send(m);
}

void Robot::send_hello() {
  Message m;
  m.clear(T_HELLO, 0);
  m.v[HELLO_PROTOCOL_VERSION] = PROTOCOL_VERSION;
  strcpy(m.text[0], ODOCAL_FIRMWARE_VERSION);
  strcpy(m.text[1], id_);
  m.v[HELLO_EDITION] = ODOCAL_EDITION;
  m.v[HELLO_STATE] = s_.mode;
  m.v[HELLO_PARAMS_VERSION] = static_cast<int32_t>(stored_.version);
  m.v[HELLO_RADIUS_LEFT] = stored_.radius_left_um;
  m.v[HELLO_RADIUS_RIGHT] = stored_.radius_right_um;
  m.v[HELLO_HALF_WHEELBASE] = stored_.half_wheelbase_um;
  m.v[HELLO_COUNTS_MILLI] = stored_.counts_milli;
  send(m);
}

void Robot::send_params(uint16_t ref_seq) {
  Message m;
  m.clear(T_PARAMS, 0);
  m.v[P_REF_SEQ] = ref_seq;
  m.v[P_VERSION] = static_cast<int32_t>(stored_.version);
  m.v[P_RADIUS_LEFT] = stored_.radius_left_um;
  m.v[P_RADIUS_RIGHT] = stored_.radius_right_um;
  m.v[P_HALF_WHEELBASE] = stored_.half_wheelbase_um;
  m.v[P_COUNTS_MILLI] = stored_.counts_milli;
  send(m);
}

void Robot::send_result(uint8_t status) {
  Message m;
  m.clear(T_RESULT, 0);
  m.v[RES_RUN_ID] = static_cast<int32_t>(s_.run.run_id);
  m.v[RES_PROCEDURE] = s_.run.procedure;
  m.v[RES_STATUS] = status;
  m.v[RES_N_SEGMENTS] = s_.run.n_segments;
  m.v[RES_X] = round_i32(odo_.x() * 1000.0f);
  m.v[RES_Y] = round_i32(odo_.y() * 1000.0f);
  m.v[RES_THETA] = round_i32(odo_.theta() * 1e6f);
  m.v[RES_DISTANCE] = s_.run.distance_um;
  send(m);
}

void Robot::send_telemetry() {
  Message m;
  m.clear(T_TELEMETRY, 0);
  m.v[TM_T] = static_cast<int32_t>(s_.t_ms);
  m.v[TM_COUNTS_LEFT] = s_.counts_l;
  m.v[TM_COUNTS_RIGHT] = s_.counts_r;
  m.v[TM_X] = round_i32(odo_.x() * 1000.0f);
  m.v[TM_Y] = round_i32(odo_.y() * 1000.0f);
  m.v[TM_THETA] = round_i32(odo_.theta() * 1e6f);
  for (uint8_t j = 0; j < N_SENSORS; ++j) m.sensors[j] = s_.readings[j] > 1000 ? 1000 : s_.readings[j];
  send(m);
}

// ---------------------------------------------------------------------------- host messages
void Robot::receive(const uint8_t* data, size_t len, uint32_t now_ms) {
  s_.t_ms = now_ms - s_.boot_ms;
  Message m;
  FrameStatus st;
  for (size_t i = 0; i < len; ++i) {
    if (!rx_.feed(data[i], &m, &st)) continue;
    if (st == FS_OK) {
      handle(m);
    } else {
      send_error(0, st == FS_UNKNOWN_TYPE ? EC_UNKNOWN_TYPE : EC_BAD_FRAME);
    }
  }
}

void Robot::handle(const Message& m) {
  switch (m.type) {
    case T_HELLO_REQ:
      if (m.v[HELLO_REQ_PROTOCOL_VERSION] != PROTOCOL_VERSION) {
        send_reply(T_REJECT, m.seq, RJ_PROTOCOL_VERSION);
      }
      send_hello();
      break;
    case T_PARAMS_GET:
      send_params(m.seq);
      break;
    case T_PARAMS_SET:
      params_set(m);
      break;
    case T_RUN:
    case T_MOVE:
      run_request(m);
      break;
    case T_STOP: {
      send_reply(T_ACK, m.seq, 0);
      if (s_.mode != ST_IDLE) abort_run(AB_STOP);
      break;
    }
    case T_SET_ID: {
      if (!store_.store(m.text[0], stored_)) {
        send_error(m.seq, EC_EEPROM);
        break;
      }
      memcpy(id_, m.text[0], ROBOT_ID_MAX);  // decoded ids are 1..8 chars, NUL-terminated
      id_[ROBOT_ID_MAX] = 0;
      s_.display_dirty = true;
      send_reply(T_ACK, m.seq, 0);
      break;
    }
    default:  // a robot -> host message sent to the robot
      send_error(m.seq, EC_UNKNOWN_TYPE);
      break;
  }
}

void Robot::params_set(const Message& m) {
  if (s_.mode != ST_IDLE) {
    send_error(m.seq, EC_BAD_STATE);
    return;
  }
  Params p;
  p.version = m.u(PS_VERSION);
  p.radius_left_um = m.v[PS_RADIUS_LEFT];
  p.radius_right_um = m.v[PS_RADIUS_RIGHT];
  p.half_wheelbase_um = m.v[PS_HALF_WHEELBASE];
  p.counts_milli = m.v[PS_COUNTS_MILLI];
  if (!params_valid(p)) {
    send_error(m.seq, EC_PARAMS_OUT_OF_BOUNDS);
    return;
  }
  const bool ok = store_.store(id_, p);
  // Read back what is stored now: that is what the robot runs with and what it reports.
  char id[ROBOT_ID_MAX + 1];
  Params q;
  if (!ok || store_.load(id, &q) != LOAD_OK) {
    send_error(m.seq, EC_EEPROM);
    return;
  }
  stored_ = q;
  apply_params();
  s_.display_dirty = true;
  send_params(m.seq);
}

void Robot::run_request(const Message& m) {
  RunCtx& rc = *opaque(&s_.run);
  if (s_.mode != ST_IDLE) {
    // A retransmitted Run (the host missed the Accept: same run_id, new seq) is accepted again
    // without restarting; another run_id is refused while busy.
    if (m.u(RUN_ID) == rc.run_id) {
      send_reply(T_ACCEPT, m.seq, m.v[RUN_ID]);
    } else {
      send_reply(T_REJECT, m.seq, RJ_BUSY);
    }
    return;
  }
  // A Move is a run of procedure 5 (a Run may not ask for it); one lap of a line run (the
  // circuit, the strip: turn_around ignores laps); the pose target must lie within leg 1.
  const bool mv = m.type == T_MOVE;
  uint8_t proc = PROC_MOVE;
  if (!mv) {
    proc = static_cast<uint8_t>(m.v[RUN_PROCEDURE]);
    if (proc == PROC_MOVE || (proc <= PROC_LINEAR && m.v[RUN_LAPS] != 1) ||
        (proc == PROC_UMBMARK_TARGET && m.v[RUN_SIZE] < TARGET_MIN_SIDE_MM)) {
      send_reply(T_REJECT, m.seq, RJ_BAD_ARGUMENT);
      return;
    }
  }
  send_reply(T_ACCEPT, m.seq, m.v[RUN_ID]);
  memset(&s_.run, 0, sizeof(s_.run));
  rc.run_id = m.u(RUN_ID);
  rc.procedure = proc;
  rc.speed_mm_s = static_cast<uint16_t>(m.v[RUN_SPEED]);  // (MV_SPEED: the same field)
  rc.telemetry_period_ms = static_cast<uint16_t>(m.v[RUN_TELEMETRY_PERIOD]);
  rc.start_on_button = static_cast<uint8_t>(m.v[RUN_START_ON_BUTTON]);
  if (mv) {
    rc.turn_cdeg = static_cast<int16_t>(m.v[MV_TURN]);
    rc.size_mm = static_cast<uint16_t>(m.v[MV_DISTANCE]);
    rc.final_cdeg = static_cast<int16_t>(m.v[MV_FINAL_TURN]);
    rc.telemetry_period_ms = static_cast<uint16_t>(m.v[MV_TELEMETRY_PERIOD]);
    rc.start_on_button = static_cast<uint8_t>(m.v[MV_START_ON_BUTTON]);
  } else {
    rc.direction = static_cast<uint8_t>(m.v[RUN_DIRECTION]);
    rc.laps = static_cast<uint8_t>(m.v[RUN_LAPS]);
    rc.size_mm = static_cast<uint16_t>(m.v[RUN_SIZE]);
    rc.final_cdeg = rc.direction == DIR_CCW ? 18000 : -18000;  // turn_around's half turn
  }
  s_.display_dirty = true;
  if (rc.start_on_button) {
    s_.mode = ST_WAITING_BUTTON;
    send_event(EV_WAITING_BUTTON, 0);
  } else {
    start();
  }
}

// ---------------------------------------------------------------------------- run lifecycle
void Robot::start() {
  RunCtx& r = *opaque(&s_.run);
  r.start_ms = s_.t_ms;
  s_.mode = ST_RUNNING;
  odo_.reset();
  s_.speed = static_cast<float>(r.speed_mm_s);
  memset(&s_.lp, 0, sizeof(s_.lp));
  s_.last_seen_ms = s_.t_ms;
  s_.crossing_end = -1.0f;
  s_.tick_fresh = true;  // the first sample sets the tick sensors' state, without an edge
  // the wheels are at rest: the edge-timed speed restarts at 0 from this instant, so a run's
  // first speed estimate does not depend on how long the robot stood still (as the model)
  s_.v_meas[0] = s_.v_meas[1] = 0.0f;
  s_.edge_c[0] = s_.counts_l;
  s_.edge_c[1] = s_.counts_r;
  s_.edge_t_us[0] = s_.edge_t_us[1] = (s_.boot_ms + s_.t_ms) * 1000u;
  // Timeout: three times the expected duration plus 10 s (as simswarm.firmware), in integer
  // milliseconds: UMBmark laps x (4 sides at v + 4 quarter turns of L = 42.7 mm at 40 mm/s
  // (6.707 s) + 8 s of stops); a line run (its length + 400 mm of leads) at v, the circuit's
  // length taken as (2 + pi) x size (two straights and an arc of radius at most `size`);
  // turn_around size_mm at v, its half turn (3.354 s) and 6 s; a move its turns at 40 mm/s
  // (0.18631 ms per centidegree), its straight at v and 2 s per part.
  const uint32_t v = r.speed_mm_s > 1 ? r.speed_mm_s : 1;
  const uint32_t size = r.size_mm;
  uint32_t expect_ms;
  if (r.procedure <= PROC_LINEAR || r.procedure == PROC_TURN_AROUND) {  // line following
    const uint32_t length_um = r.procedure == PROC_CIRCUIT ? size * 51416u / 10u : size * 1000u;
    uint32_t lead_um = 400000u, turn_ms = 0;
    if (r.procedure == PROC_TURN_AROUND) {
      lead_um = 0;
      turn_ms = 3354u + 6000u;
    }
    expect_ms = (length_um + lead_um) / v + turn_ms;
    s_.uses_ticks = r.procedure <= PROC_LINEAR;  // turn_around crosses ticks without events
    s_.steer = STEER_LINE;
    s_.vmode = V_CRUISE;
    s_.check = CHECK_NONE;
  } else if (r.procedure == PROC_MOVE) {
    const int16_t t = r.turn_cdeg, f = r.final_cdeg;
    uint32_t e = 1000u * size / v;
    if (size) e += 2000u;
    if (t) e += 2000u + static_cast<uint32_t>(t < 0 ? -t : t) * 12210u / 65536u;
    if (f) e += 2000u + static_cast<uint32_t>(f < 0 ? -f : f) * 12210u / 65536u;
    expect_ms = e;
    s_.h_target = 0.0f;  // the straight holds it (unless the first turn sets another)
  } else {
    expect_ms = r.laps * (4000u * size / v + 6707u + 8000u);
    if (r.procedure == PROC_UMBMARK_TARGET) {  // the slow stretch of leg 1 and the search
      expect_ms += (size - 180u + 750u) * 1000u / 30u + 2000u;
    }
    leg(0);
  }
  s_.deadline_ms = s_.t_ms + 3u * expect_ms + 10000u;
  s_.has_deadline = true;
  s_.telem_period = r.telemetry_period_ms;
  s_.telem_next = s_.t_ms + s_.telem_period;
  s_.display_dirty = true;
  send_event(EV_RUN_START, 0);
  if (r.procedure == PROC_MOVE) next_part();
}

void Robot::idle() {
  record_fix(-1, NO_SLOW);
  s_.mode = ST_IDLE;
  s_.steer = STEER_NONE;
  s_.vmode = V_STOP;
  s_.check = CHECK_NONE;
  memset(&s_.lp, 0, sizeof(s_.lp));  // (the rest of the block is reset again at the next start)
  s_.telem_period = 0;
  s_.uses_ticks = false;
  s_.has_deadline = false;
  s_.display_dirty = true;
}

void Robot::finish() {
  send_result(RS_OK);
  send_event(EV_RUN_END, 0);
  idle();
}

void Robot::abort_run(uint8_t reason) {
  send_result(RS_ABORTED);
  send_event(EV_RUN_ABORT, reason);
  idle();
}

// ----------------------------------------------------------------------------------- UMBmark
void Robot::leg(uint8_t k) {
  RunCtx& r = *opaque(&s_.run);
  // Corners (0,0), (S,0), (S,+-S), (0,+-S) in the odometry frame (+ ccw, - cw); leg k runs
  // from corner k % 4 to the next, along (1,0), (0,+-1), (-1,0), (0,-+1).
  static const int8_t dir_x[4] = {1, 0, -1, 0};
  static const int8_t dir_y[4] = {0, 1, 0, -1};
  const float side = static_cast<float>(r.size_mm);
  const float sgn = sign_dir();
  const uint8_t a = k % 4;
  r.leg = k;
  s_.h_target = sgn * HALF_PI_F * k;
  straight(side, dir_x[a], sgn * dir_y[a]);
  s_.leg_x0 = (a == 1 || a == 2) ? side : 0.0f;  // from the corner, not from the odometry
  s_.leg_y0 = a >= 2 ? sgn * side : 0.0f;
  if (r.procedure == PROC_UMBMARK_TARGET && k == 0) record_fix(FIX_START, TARGET_SLOW_FROM_MM);
}

void Robot::settle(uint8_t then, uint8_t steer) {
  s_.run.then = then;
  s_.steer = steer;
  s_.vmode = V_STOP;
  s_.check = CHECK_SETTLE;
  s_.lp.settle_cnt = 0;
}

void Robot::turn_to(float heading) {
  s_.h_target = heading;
  s_.turn_sign = heading > odo_.theta() ? 1.0f : -1.0f;
  s_.steer = STEER_TURN;
  s_.vmode = V_STOP;
  s_.check = CHECK_TURN;
}

void Robot::on_settled() {
  switch (s_.run.then) {
    case THEN_FINISH:
      finish();
      break;
    case THEN_TURN:
      turn_to(sign_dir() * HALF_PI_F * (s_.run.leg + 1));
      break;
    case THEN_LEG:
      leg(static_cast<uint8_t>(s_.run.leg + 1));
      break;
    case THEN_SEARCH:
      search();
      break;
    case THEN_PART:
      next_part();
      break;
    default:
      break;
  }
}

// ------------------------------------------------------------------ the pose target's fixes
// Record pose fix `fix` (-1: stop) on the current leg from `slow_from` of progress along it, at
// the target speed; the edge detectors start fresh (the first sample sets them, no edge).
void Robot::record_fix(int8_t fix, float slow_from) {
  RunCtx& r = *opaque(&s_.run);
  r.fix = static_cast<uint8_t>(fix);
  memset(r.lines, 0, sizeof(r.lines));
  s_.xing_on = fix >= 0;
  s_.xing_fresh = true;
  s_.slow_from = fix >= 0 ? slow_from : NO_SLOW;
}

// A straight leg of `len` mm from where the odometry says the robot is, along the unit vector
// (dx, dy), holding the heading h_target; the trapezoid ends at its end (control()).
void Robot::straight(float len, float dx, float dy) {
  s_.leg_x0 = odo_.x();
  s_.leg_y0 = odo_.y();
  s_.leg_dx = dx;
  s_.leg_dy = dy;
  s_.leg_len = len;
  s_.steer = STEER_HEADING;
  s_.vmode = V_LEG;
  s_.check = CHECK_LEG;
}

// The end fix: forward along the start heading (the odometry's +x) from where the odometry
// says the robot is, at the target speed, for at most SEARCH_MAX_MM.
void Robot::search() {
  s_.run.searching = true;
  straight(SEARCH_MAX_MM, 1.0f, 0.0f);
  record_fix(FIX_END, 0.0f);
}

// ------------------------------------------------------------------- move and turn_around
// The next part of a move (leg 0 the first turn, 1 the straight, 2 the final turn; a zero part
// is skipped), each ending in a settle that calls this again; after the last, the Result.
// Headings are targets in the odometry frame, as a UMBmark's corners are: each turn is by its
// angle from the heading the robot held (h_target: 0 at the start; turn_around: the heading at
// the line's end, where it joins at part 2 with half a turn in its direction), and the straight
// runs from the move's start along the first turn's heading. So a part's small error is taken
// out by the next one, not carried.
void Robot::next_part() {
  RunCtx& r = *opaque(&s_.run);
  int16_t cdeg;
  for (;;) {
    const uint8_t k = r.leg++;
    if (k == 1) {
      if (!r.size_mm) continue;
      const float h = s_.h_target;
      straight(static_cast<float>(r.size_mm), cosf(h), sinf(h));
      s_.leg_x0 = s_.leg_y0 = 0.0f;
      return;
    }
    if (k > 2) return finish();
    cdeg = k ? r.final_cdeg : r.turn_cdeg;
    if (cdeg) break;
  }
  turn_to(s_.h_target + static_cast<float>(cdeg) * (PI_F / 18000.0f));
}

// Rising edges of the sensors in `mask` (bit j = DN(j+1)): one Crossing each, sent at once.
void Robot::on_crossings(uint8_t mask) {
  RunCtx& r = *opaque(&s_.run);
  uint8_t fewest = 255;
  for (uint8_t j = 0; j < N_SENSORS; ++j) {
    const uint8_t k = r.lines[j];
    if (mask & (1u << j)) {
      if (k < 255) r.lines[j] = static_cast<uint8_t>(k + 1);
      if (k <= TARGET_MAX_LINE) {
        Message m;
        m.clear(T_CROSSING, 0);
        m.v[CR_RUN_ID] = static_cast<int32_t>(r.run_id);
        m.v[CR_FIX] = r.fix;
        m.v[CR_LINE] = k;
        m.v[CR_SENSOR] = j;
        m.v[CR_COUNTS_LEFT] = s_.counts_l;
        m.v[CR_COUNTS_RIGHT] = s_.counts_r;
        send(m);
      }
    }
    if (r.lines[j] < fewest) fewest = r.lines[j];
  }
  if (r.searching && fewest >= TARGET_LINES) {
    record_fix(-1, NO_SLOW);
    settle(THEN_FINISH, STEER_HEADING);
  }
}

// ------------------------------------------------------------------------------- tick logic
void Robot::on_tick(uint8_t mask) {
  RunCtx& r = *opaque(&s_.run);
  send_event(EV_TICK, mask);
  if (odo_.travel() < s_.crossing_end) return;  // the other sensor of the same crossing
  s_.crossing_end = odo_.travel() + CROSSING_WINDOW_MM;
  const uint8_t k = r.n_crossings++;
  if (k == 0) {
    r.first_l = s_.counts_l;
    r.first_r = s_.counts_r;
  }
  const uint8_t n_sections = r.procedure == PROC_CIRCUIT ? 3 : 1;
  if (k >= 1) {
    Message m;
    m.clear(T_SEGMENT, 0);
    m.v[SEG_RUN_ID] = static_cast<int32_t>(r.run_id);
    m.v[SEG_INDEX] = k - 1;
    m.v[SEG_KIND] = (n_sections == 3 && k == 2) ? SEG_TURN : SEG_STRAIGHT;
    m.v[SEG_DELTA_LEFT] = s_.counts_l - r.prev_l;
    m.v[SEG_DELTA_RIGHT] = s_.counts_r - r.prev_r;
    m.v[SEG_DURATION] = static_cast<int32_t>(s_.t_ms - r.prev_t);
    send(m);
    ++r.n_segments;
    send_event(EV_SEGMENT_END, k - 1);
  }
  r.prev_l = s_.counts_l;
  r.prev_r = s_.counts_r;
  r.prev_t = s_.t_ms;
  if (k == n_sections) {
    if (r.procedure == PROC_LINEAR) {
      // D = pi (R_l de_l + R_r de_r) / C: the mean wheel travel between the two crossings.
      const float d_mm = 0.5f * (odo_.k_left() * static_cast<float>(s_.counts_l - r.first_l) +
                                 odo_.k_right() * static_cast<float>(s_.counts_r - r.first_r));
      r.distance_um = round_i32(d_mm * 1000.0f);
    }
    s_.uses_ticks = false;
    settle(THEN_FINISH, STEER_LINE);
  }
}

// ------------------------------------------------------------------------------ the button
void Robot::button(bool pressed, uint32_t t) {
  if (pressed && !s_.button_was) {
    s_.button_since = t;
    s_.long_fired = false;
  } else if (pressed && !s_.long_fired && s_.mode == ST_IDLE && t - s_.button_since >= BUTTON_LONG_MS) {
    s_.long_fired = true;
    s_.calibrate_req = true;
  } else if (!pressed && s_.button_was) {
    const uint32_t held = t - s_.button_since;
    if (!s_.long_fired && held >= BUTTON_DEBOUNCE_MS && s_.mode == ST_WAITING_BUTTON) start();
  }
  s_.button_was = pressed;
}

bool Robot::take_calibrate_request() {
  const bool r = s_.calibrate_req;
  s_.calibrate_req = false;
  return r;
}

bool Robot::take_display_dirty() {
  const bool r = s_.display_dirty;
  s_.display_dirty = false;
  return r;
}

// ----------------------------------------------------------------------------- control loop
void Robot::control(const Inputs& in, Outputs* out) {
  State& s = *opaque(&s_);
  s.t_ms = in.now_ms - s.boot_ms;
  s.counts_l = in.counts_left - s.c_off_l;
  s.counts_r = in.counts_right - s.c_off_r;
  const int32_t c[2] = {s.counts_l, s.counts_r};
  const int32_t de[2] = {s.counts_l - s.c_prev_l, s.counts_r - s.c_prev_r};
  s.c_prev_l = s.counts_l;
  s.c_prev_r = s.counts_r;
  memcpy(s.readings, in.sensors, sizeof(s.readings));
  button(in.button_a, s.t_ms);
  out->motor_left = out->motor_right = 0;

  // 1. odometry (exact arc) with the parameters in force
  float d[2];
  odo_.update(de[0], de[1], &d[0], &d[1]);
  // 2. wheel speeds from encoder edge timestamps: v = k (c - c_e) / (t - t_e) between this
  // period's latest edge and an earlier one; without a new edge |v| <= k / (t_now - t_e)
  const float k_mm[2] = {odo_.k_left(), odo_.k_right()};
  for (uint8_t w = 0; w < 2; ++w) {
    const uint32_t t_edge = in.now_us - in.edge_age_us[w];
    float v;
    if (de[w] != 0) {
      uint32_t span = t_edge - s.edge_t_us[w];
      if (span < 100u || span > 0x7FFFFFFFul) span = 100u;
      v = k_mm[w] * static_cast<float>(c[w] - s.edge_c[w]) * 1e6f / static_cast<float>(span);
      s.edge_c[w] = c[w];
      s.edge_t_us[w] = t_edge;
    } else {
      uint32_t age = in.now_us - s.edge_t_us[w];
      if (age < 100u) age = 100u;
      if (age > 0x7FFFFFFFul) age = 0x7FFFFFFFul;
      const float bound = k_mm[w] * 1e6f / static_cast<float>(age);
      v = clampf(s.v_meas[w], -bound, bound);
    }
    s.v_meas[w] += SPEED_FILTER * (v - s.v_meas[w]);
  }
  if (s.mode != ST_RUNNING) return;  // nothing else to do (as simswarm: motors off)

  // 3. steering target u (mm/s): v_l = v - u, v_r = v + u
  const float lw = odo_.half_wheelbase();
  float u_t = 0.0f;
  bool seen = true;
  if (s.steer == STEER_LINE) {
    // line position from the inner sensors DN2..DN4 (weighted centroid above a floor)
    static const int16_t inner_y[3] = ODOCAL_INNER_Y_TENTH_MM;
    int32_t tot = 0, wy = 0;
    int16_t top = 0;
    for (uint8_t j = 0; j < 3; ++j) {
      const int16_t r = static_cast<int16_t>(s.readings[j + 1]);
      const int16_t w = r - LINE_FLOOR;
      if (r > top) top = r;
      if (w > 0) {
        tot += w;
        wy += static_cast<int32_t>(w) * inner_y[j];
      }
    }
    seen = top > LINE_SEEN;
    if (seen) s.last_seen_ms = s.t_ms;
    const float pos = seen ? static_cast<float>(wy) / (10.0f * static_cast<float>(tot)) : s.lp.line_last;
    s.lp.line_last = pos;
    s.lp.line_integ += pos * DT;
    u_t = LINE_KP * pos + LINE_KI * s.lp.line_integ + (LINE_KD / DT) * (pos - s.lp.line_prev);
    s.lp.line_prev = pos;
  }
  float rem_leg = 0.0f;
  if (s.steer == STEER_HEADING || s.check == CHECK_LEG) {
    const float ex = odo_.x() - s.leg_x0, ey = odo_.y() - s.leg_y0;
    rem_leg = s.leg_len - (ex * s.leg_dx + ey * s.leg_dy);
    if (s.steer == STEER_HEADING) {
      const float cross = s.leg_dx * ey - s.leg_dy * ex;
      u_t = (HEADING_KP * (s.h_target - odo_.theta()) - CROSS_TRACK_K * cross) * lw;
    }
  }
  // line and heading corrections act in proportion to the forward speed (none at rest)
  u_t *= clampf(s.lp.v_sp / s.speed, 0.0f, 1.0f);
  const float e_th = s.h_target - odo_.theta();
  if (s.steer == STEER_TURN) {
    const float w_max = TURN_SPEED_MM_S / lw;
    const float alpha = 0.8f * ACCEL_LIMIT_MM_S2 / lw;
    const float w_prof = sqrtf(2.0f * alpha * fabsf(e_th));
    // sign(e) min(w_max, w_prof): (w_prof is 0 where e is)
    const float w = w_max < w_prof ? w_max : w_prof;
    u_t = (e_th < 0.0f ? -w : w) * lw;
  }
  const float a_dt = ACCEL_LIMIT_MM_S2 * DT;
  s.lp.u_sp = s.steer == STEER_LINE ? u_t : s.lp.u_sp + clampf(u_t - s.lp.u_sp, -a_dt, a_dt);
  // 4. forward speed target, ramped: cruise, or a trapezoid ending at the leg's end, or 0
  float v_t = s.vmode == V_CRUISE ? s.speed : 0.0f;
  if (s.vmode == V_LEG) {
    const float v_leg = sqrtf(2.0f * ACCEL_LIMIT_MM_S2 * (rem_leg > 0.0f ? rem_leg : 0.0f));
    v_t = s.speed < v_leg ? s.speed : v_leg;
    if (s.leg_len - rem_leg >= s.slow_from && v_t > TARGET_SPEED_MM_S) v_t = TARGET_SPEED_MM_S;
  }
  s.lp.v_sp += clampf(v_t - s.lp.v_sp, -a_dt, a_dt);
  // 5. wheel-speed PID with feed-forward; a zero set-point brakes (command 0), and a command
  // never opposes its set-point's sign
  const float sp_w[2] = {s.lp.v_sp - s.lp.u_sp, s.lp.v_sp + s.lp.u_sp};
  int16_t cmd[2];
  for (uint8_t w = 0; w < 2; ++w) {
    const bool active = sp_w[w] != 0.0f;
    const float e = sp_w[w] - s.v_meas[w];
    s.lp.integ[w] += e * DT;
    if (!active) s.lp.integ[w] = 0.0f;
    const float lim = MOTOR_MAX / WHEEL_KI;
    s.lp.integ[w] = clampf(s.lp.integ[w], -lim, lim);
    float u = (MOTOR_MAX / TOP_SPEED_MM_S) * sp_w[w] + WHEEL_KP * e + WHEEL_KI * s.lp.integ[w];
    if (WHEEL_KD != 0.0f) {
      u += (WHEEL_KD / DT) * (e - s.lp.e_prev[w]);
      s.lp.e_prev[w] = e;
    }
    u = static_cast<float>(lrintf(clampf(u, -MOTOR_MAX, MOTOR_MAX)));  // half to even
    cmd[w] = (active && u * sp_w[w] >= 0.0f) ? static_cast<int16_t>(u) : 0;
  }
  out->motor_left = cmd[0];
  out->motor_right = cmd[1];

  // 6. events
  bool tick[2] = {false, false};
  if (s.uses_ticks) {
    for (uint8_t k = 0; k < 2; ++k) {
      const int16_t r = static_cast<int16_t>(s.readings[k == 0 ? 0 : 4]);
      if (s.tick_fresh) s.tick_low[k] = r < TICK_RISE;
      tick[k] = s.tick_low[k] && r >= TICK_RISE;
      if (tick[k]) s.tick_low[k] = false;
      if (r <= TICK_FALL) s.tick_low[k] = true;
    }
  }
  uint8_t xmask = 0;  // the pose fix: rising edges of all five sensors, the tick rule
  if (s.xing_on && s.leg_len - rem_leg >= s.slow_from) {
    for (uint8_t j = 0; j < N_SENSORS; ++j) {
      const int16_t r = static_cast<int16_t>(s.readings[j]);
      if (s.xing_fresh) s.xing_low[j] = r < TICK_RISE;
      if (s.xing_low[j] && r >= TICK_RISE) {
        s.xing_low[j] = false;
        xmask = static_cast<uint8_t>(xmask | (1u << j));
      }
      if (r <= TICK_FALL) s.xing_low[j] = true;
    }
    s.xing_fresh = false;
  }
  const bool leg_done = s.check == CHECK_LEG && rem_leg <= LEG_TOLERANCE_MM;
  bool turn_done = false;
  if (s.check == CHECK_TURN) {
    // done when what is left is what braking will still turn (yaw rate x coast time)
    const float yaw = fabsf(s.v_meas[1] - s.v_meas[0]) * 0.5f / lw;
    const float coast = TURN_COAST_S * yaw;
    const float left = coast > TURN_TOLERANCE_RAD ? coast : TURN_TOLERANCE_RAD;
    turn_done = fabsf(e_th) <= left || e_th * s.turn_sign < 0.0f;
  }
  bool settled = false;
  if (s.check == CHECK_SETTLE) {
    const bool still = fabsf(s.v_meas[0]) < SETTLE_SPEED_MM_S &&
                       fabsf(s.v_meas[1]) < SETTLE_SPEED_MM_S && s.lp.v_sp == 0.0f && s.lp.u_sp == 0.0f;
    s.lp.settle_cnt = still ? s.lp.settle_cnt + 1 : 0;
    settled = s.lp.settle_cnt >= SETTLE_STEPS;
  }
  // Line following: the line lost for LINE_LOST_MS aborts (line_lost); for turn_around that is
  // the line's end, and no line at the run's first sample, or more than size_mm of travel
  // before that end, aborts (line_lost, line_end_not_found).
  uint8_t lost = 0;  // the abort reason
  bool line_end = false;
  if (s.steer == STEER_LINE) {
    const bool gone = s.t_ms - s.last_seen_ms >= LINE_LOST_MS;
    if (s.run.procedure == PROC_TURN_AROUND) {
      line_end = gone;
      if (s.tick_fresh && !seen) {
        lost = AB_LINE_LOST;
      } else if (odo_.travel() > static_cast<float>(s.run.size_mm)) {
        lost = AB_LINE_END_NOT_FOUND;
      }
    } else if (gone) {
      lost = AB_LINE_LOST;
    }
  }
  s.tick_fresh = false;
  if (in.battery_mv != BATTERY_UNKNOWN && in.battery_mv < BATTERY_MIN_MV) {
    if (s.lp.battery_low_ms < BATTERY_LOW_MS) s.lp.battery_low_ms += CONTROL_PERIOD_MS;
  } else {
    s.lp.battery_low_ms = 0;
  }

  // times are uint32 ms that wrap (millis(), 49.7 days): compare by the signed difference
  if (s.telem_period > 0 && static_cast<int32_t>(s.t_ms - s.telem_next) >= 0) {
    s.telem_next += s.telem_period;
    send_telemetry();
  }
  if (tick[0] || tick[1]) on_tick(static_cast<uint8_t>((tick[0] ? 1 : 0) | (tick[1] ? 2 : 0)));
  if (xmask) on_crossings(xmask);
  if (s.mode != ST_RUNNING) return;
  if (s.has_deadline && static_cast<int32_t>(s.t_ms - s.deadline_ms) >= 0) {
    abort_run(AB_TIMEOUT);
  } else if (lost) {
    abort_run(lost);
  } else if (line_end) {
    // turn_around: stop under heading hold on the heading it has now (along a line from
    // here), settle, then the half turn from that heading (part 2)
    const float h = odo_.theta();
    s.h_target = h;
    straight(0.0f, cosf(h), sinf(h));
    s.run.leg = 2;
    settle(THEN_PART, STEER_HEADING);
  } else if (s.lp.battery_low_ms >= BATTERY_LOW_MS) {
    abort_run(AB_POWER);
  } else if (leg_done && s.check == CHECK_LEG) {  // (a complete end fix has stopped it)
    if (s.run.searching) {
      abort_run(AB_TARGET_NOT_FOUND);
    } else {
      record_fix(-1, NO_SLOW);
      settle(s.run.procedure == PROC_MOVE ? THEN_PART : THEN_TURN, STEER_HEADING);
    }
  } else if (turn_done) {
    uint8_t then = THEN_PART;  // move, turn_around
    if (s.run.procedure < PROC_TURN_AROUND) {
      const bool last = s.run.leg >= 4 * s.run.laps - 1;
      const uint8_t at_end = s.run.procedure == PROC_UMBMARK_TARGET ? THEN_SEARCH : THEN_FINISH;
      then = last ? at_end : static_cast<uint8_t>(THEN_LEG);
    }
    settle(then, STEER_NONE);
  } else if (settled) {
    on_settled();
  }
}

}  // namespace odocal
