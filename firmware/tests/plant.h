// A simple kinematic plant for the host tests: a differential-drive robot with first-order
// motors and integer encoders, on a printed track (circuit, linear strip, the station's pose
// target or blank floor) seen by five line sensors. Deterministic (no noise unless asked), so tests can check exact behaviour.
#ifndef ODOCAL_TEST_PLANT_H
#define ODOCAL_TEST_PLANT_H

#include <cstdint>
#include <vector>

#include "../odocal3pi/src/procedures.h"

namespace plant {

struct Body {
  double radius_left = 16.0, radius_right = 16.0, half_wheelbase = 42.7;
  double counts_per_rev = 358.3308;  // the Standard edition's true value (358.331 nominal)
  double gain_left = 1.0, gain_right = 1.0;
  double top_speed = 1500.0;  // rim speed at command 400 on a 16 mm wheel, mm/s
  double tau = 0.05;          // motor time constant, s
};

struct Track {
  // TARGET: the pose target of schemas/station.py in its own frame (S at the origin, x towards
  // the target): lines 19 mm wide across x = 280 and 480, a diagonal through 380 at 8.5 deg.
  enum Kind { BLANK, CIRCUIT, LINEAR, TARGET } kind = BLANK;
  double straight = 500.0;    // circuit straights / strip length
  double arc_radius = 150.0;  // circuit arc (centreline)
  double lead = 200.0;
  double line_width = 19.0;
  double tick_width = 19.0;   // along the line
  double tick_length = 60.0;  // across the line
  // Coverage (0..1) of a sensor disc of radius r centred at (x, y).
  double coverage(double x, double y, double r) const;
};

class Robot {
 public:
  Robot(const Body& body, const Track& track) : body_(body), track_(track) {}
  void place(double x, double y, double theta);
  // Advance by dt seconds with motor commands (-400..400).
  void step(int16_t left, int16_t right, double dt);
  int32_t counts_left() const;
  int32_t counts_right() const;
  // Seconds since each encoder's latest count edge (as the encoder interrupt's timestamps
  // give it), at most max_age: from the fractional position past the last boundary and the
  // current count rate (the simulator's rule).
  double edge_age(int wheel, double max_age) const;
  void sensors(uint16_t out[5]) const;  // calibrated readings 0..1000, DN1..DN5
  double x() const { return x_; }
  double y() const { return y_; }
  double theta() const { return th_; }
  bool blocked = false;  // wheels held: commands have no effect
  Body body_;
  Track track_;

 private:
  double x_ = 0, y_ = 0, th_ = 0;
  double w_[2] = {0, 0};       // wheel angular speeds, rad/s
  double phi_[2] = {0, 0};     // wheel angles, rad
  double phase_[2] = {0.25, 0.6};
};

// Sensor row geometry (the simulator's defaults): 38 mm ahead of the axle, DN1..DN5 lateral.
extern const double SENSOR_FORWARD_MM;
extern const double SENSOR_Y_MM[5];
extern const double FOOTPRINT_MM;

// The firmware core and a plant stepped together, like simswarm's fleet does.
class Rig {
 public:
  Rig(const Body& body, const Track& track, odocal::EepromIo& ee, odocal::FrameSink& sink)
      : bot(body, track), fw(ee, sink) {}
  void boot() { fw.boot(now_ms, bot.counts_left(), bot.counts_right()); }
  void send(const odocal::Message& m);
  // One control period (10 ms): firmware control, then two 5 ms plant steps.
  void step();
  // Step until the firmware is idle again (or max_ms passes); returns the steps taken.
  int run_until_idle(uint32_t max_ms);
  Robot bot;
  odocal::Robot fw;
  uint32_t now_ms = 1000;  // arbitrary boot time: the core works in time since boot
  bool button = false;
  uint16_t battery_mv = odocal::BATTERY_UNKNOWN;
  odocal::Outputs last = {0, 0};
  std::vector<odocal::Outputs> history;
};

}  // namespace plant

#endif
