// The firmware core: protocol handling, parameter storage and the procedures (circuit, linear,
// UMBmark, UMBmark from the pose target, turn_around, and the Move message) as state
// machines, with no hardware dependency (the sketch's glue feeds it; host tests drive it).
//
// Behaviour mirrors simswarm/firmware.py (the simulator's model of this firmware) step for step:
// the same control law (odometry, wheel-speed filter, line centroid, tick rising edges with
// hysteresis, line PID / heading hold / on-the-spot turn profile, acceleration-limited
// set-points, wheel PID with feed-forward), the same procedures and the same messages in the
// same order. UMBmark from the pose target (procedure 3) sends each sensor's rising edge over the
// target as a Crossing frame at once (28 bytes at most, at 30 mm/s a few per second: the CDC
// link takes them as they come, so nothing is buffered in RAM). The glue calls control() every CONTROL_PERIOD_MS with the encoder counts and the
// calibrated line-sensor readings, and applies the returned motor commands.
#ifndef ODOCAL_PROCEDURES_H
#define ODOCAL_PROCEDURES_H

#include <stddef.h>
#include <stdint.h>

#include "config.h"
#include "odometry.h"
#include "params_store.h"
#include "protocol.h"

namespace odocal {

const uint16_t BATTERY_UNKNOWN = 0xFFFF;

struct Inputs {
  uint32_t now_ms;         // milliseconds (any origin; the core subtracts its boot time)
  uint32_t now_us;         // microseconds when the counts were sampled (wraps)
  int32_t counts_left;     // cumulative encoder counts (the glue extends the int16 counters)
  int32_t counts_right;
  uint32_t edge_age_us[2];  // time since each encoder's latest count edge (left, right)
  uint16_t sensors[N_SENSORS];  // calibrated readings 0..1000, DN1..DN5
  bool button_a;           // pressed now
  uint16_t battery_mv;     // BATTERY_UNKNOWN disables the low-battery abort
};

struct Outputs {
  int16_t motor_left;  // -400..400 (the Pololu library's range), before edition flips
  int16_t motor_right;
};

// Where encoded frames go (USB serial on the robot, a byte vector in tests).
class FrameSink {
 public:
  virtual void send_frame(const uint8_t* frame, uint8_t len) = 0;

 protected:
  ~FrameSink() {}
};

class Robot {
 public:
  Robot(EepromIo& eeprom, FrameSink& sink);

  // Power-up: load EEPROM (datasheet values and Error(eeprom) if blank or corrupt), send Hello.
  void boot(uint32_t now_ms, int32_t counts_left, int32_t counts_right);
  // Bytes from the host; every complete frame is handled at once (replies go to the sink).
  void receive(const uint8_t* data, size_t len, uint32_t now_ms);
  // One control period.
  void control(const Inputs& in, Outputs* out);

  uint8_t state() const { return s_.mode; }
  const char* robot_id() const { return id_; }
  const Params& params() const { return stored_; }
  const Odometry& odometry() const { return odo_; }
  const FrameDecoder& decoder() const { return rx_; }
  uint32_t run_id() const { return s_.run.run_id; }
  uint16_t frames_sent() const { return sent_; }
  uint16_t frames_too_big() const { return too_big_; }
  // Button A held for BUTTON_LONG_MS while idle: the glue calibrates the line sensors.
  bool take_calibrate_request();
  // Something the display shows changed since the last call.
  bool take_display_dirty();

 private:
  enum Steer { STEER_NONE, STEER_LINE, STEER_HEADING, STEER_TURN };
  enum VMode { V_STOP, V_CRUISE, V_LEG };
  enum Check { CHECK_NONE, CHECK_LEG, CHECK_TURN, CHECK_SETTLE };
  enum Then { THEN_NONE, THEN_TURN, THEN_LEG, THEN_FINISH, THEN_SEARCH, THEN_PART };

  struct RunCtx {
    uint32_t run_id;
    uint8_t procedure, direction, laps, start_on_button;
    uint16_t speed_mm_s, size_mm, telemetry_period_ms;
    uint32_t start_ms;
    uint8_t n_crossings, n_segments, leg, then;
    int32_t first_l, first_r;  // counts at the first crossing
    int32_t prev_l, prev_r;    // counts at the latest crossing
    uint32_t prev_t;
    int32_t distance_um;
    uint8_t fix;                   // the pose fix being recorded (umbmark_target)
    bool searching;                // the search after the square
    uint8_t lines[N_SENSORS];      // rising edges per sensor in the fix
    // move and turn_around: `leg` counts the parts (0 the first turn, 1 the straight of
    // size_mm, 2 the final turn; a zero part is skipped; turn_around joins at part 2 with half a
    // turn in its direction); a turn's target is the heading held (h_target) plus its angle
    int16_t turn_cdeg, final_cdeg;
  };

  // Everything below is plain data, zeroed at construction (then a few defaults set).
  // Control-loop variables a run starts from zero (one block: cleared with one memset).
  struct Loop {
    float v_sp, u_sp, integ[2], e_prev[2];
    float line_integ, line_prev, line_last;
    uint16_t battery_low_ms;
    uint8_t settle_cnt;
  };

  // Everything below is plain data, zeroed at construction (then a few defaults set).
  struct State {
    // the control loop's floats first: within reach of short displacements (< 64 bytes)
    Loop lp;
    float v_meas[2], speed;
    float leg_x0, leg_y0, leg_dx, leg_dy;
    float leg_len, h_target, turn_sign, crossing_end;
    float slow_from;  // leg progress from which the speed is capped at TARGET_SPEED_MM_S
    uint8_t mode, steer, vmode, check;
    bool tick_low[2], tick_fresh, uses_ticks, has_deadline;
    bool xing_on, xing_fresh, xing_low[N_SENSORS];  // the pose fix's edge detectors
    uint16_t telem_period;
    uint32_t boot_ms, t_ms;
    int32_t c_off_l, c_off_r, c_prev_l, c_prev_r, counts_l, counts_r;
    int32_t edge_c[2];
    uint32_t edge_t_us[2];
    uint16_t readings[N_SENSORS];
    uint32_t deadline_ms, telem_next, last_seen_ms;
    bool button_was, long_fired, calibrate_req, display_dirty;
    uint32_t button_since;
    RunCtx run;
  };

  void send(Message& m);
  void send_reply(uint8_t type, uint16_t ref_seq, int32_t value);
  void send_error(uint16_t ref_seq, uint8_t code);
  void send_event(uint8_t kind, int32_t arg);
  void send_hello();
  void send_params(uint16_t ref_seq);
  void send_result(uint8_t status);
  void send_telemetry();
  void handle(const Message& m);
  void params_set(const Message& m);
  void run_request(const Message& m);
  void load_eeprom();
  void apply_params();
  void start();
  void idle();
  void finish();
  void abort_run(uint8_t reason);
  void leg(uint8_t k);
  void settle(uint8_t then, uint8_t steer);
  void turn_to(float heading);
  void on_tick(uint8_t mask);
  void on_settled();
  void record_fix(int8_t fix, float slow_from);
  void search();
  void straight(float len, float dx, float dy);
  void next_part();
  void on_crossings(uint8_t mask);
  void button(bool pressed, uint32_t t);
  float sign_dir() const { return s_.run.direction == DIR_CCW ? 1.0f : -1.0f; }

  State s_;
  EepromIo& eeprom_io_;
  ParamsStore store_;
  FrameSink& sink_;
  FrameDecoder rx_;
  Odometry odo_;
  Params stored_;
  char id_[ROBOT_ID_MAX + 1];
  uint16_t seq_;
  uint16_t sent_, too_big_;

};

}  // namespace odocal

#endif
