#include "plant.h"

#include <algorithm>
#include <cmath>

#include "fakes.h"

namespace plant {

const double SENSOR_FORWARD_MM = 38.0;
const double SENSOR_Y_MM[5] = {24.0, 9.5, 0.0, -9.5, -24.0};
const double FOOTPRINT_MM = 3.0;

namespace {

const double PI = 3.14159265358979323846;

// Fraction of a disc of radius r centred at signed distance t from the middle of a band of
// half-width h (a linear edge ramp of width 2r: close enough to the circular-segment law).
double band(double t, double h, double r) {
  const double c = (h - std::fabs(t)) / (2.0 * r) + 0.5;
  return c < 0 ? 0 : (c > 1 ? 1 : c);
}

// A straight piece from (x0, y0) along unit (ux, uy) of length len, width w.
double piece(double x, double y, double x0, double y0, double ux, double uy, double len, double w,
             double r) {
  const double dx = x - x0, dy = y - y0;
  const double s = dx * ux + dy * uy;   // along
  const double t = -dx * uy + dy * ux;  // across
  return band(t, 0.5 * w, r) * band(s - 0.5 * len, 0.5 * len, r);
}

// Fraction of the disc on the inner side of an edge at signed distance u (u > 0: inside).
double edge(double u, double r) {
  const double c = u / (2.0 * r) + 0.5;
  return c < 0 ? 0 : (c > 1 ? 1 : c);
}

double unite(double a, double b) { return a + b - a * b; }

}  // namespace

double Track::coverage(double x, double y, double r) const {
  if (kind == BLANK) return 0.0;
  if (kind == TARGET) {
    const double c[3] = {280.0, 380.0, 480.0}, beta[3] = {0.0, 8.5 * PI / 180.0, 0.0};
    double ink = 0.0;
    for (int k = 0; k < 3; ++k) {
      const double t = (x - c[k] - y * std::tan(beta[k])) * std::cos(beta[k]);
      ink = unite(ink, band(t, 0.5 * line_width, r));
    }
    return ink * band(y, 440.0, r);
  }
  const double hw = tick_width, hl = tick_length;
  const double lead_end = edge(x + lead, r);  // the soft start of the lead-in
  double line, ticks;
  if (kind == LINEAR) {
    line = band(y, 0.5 * line_width, r) * lead_end * edge(straight + lead - x, r);
    ticks = unite(piece(x, y, -0.5 * hw, 0.0, 1, 0, hw, hl, r),
                  piece(x, y, straight - 0.5 * hw, 0.0, 1, 0, hw, hl, r));
  } else {
    const double S = straight, R = arc_radius;
    if (x < S) {  // the two straights (and their lead-ins/outs)
      line = std::max(band(y, 0.5 * line_width, r), band(y - 2 * R, 0.5 * line_width, r)) *
             lead_end;
    } else {  // the 180 degree arc, centre (S, R)
      const double rho = std::hypot(x - S, y - R);
      line = band(rho - R, 0.5 * line_width, r);
    }
    ticks = 0.0;
    const double xs[2] = {0.0, S};
    const double ys[2] = {0.0, 2 * R};
    for (double tx : xs)
      for (double ty : ys) ticks = unite(ticks, piece(x, y, tx - 0.5 * hw, ty, 1, 0, hw, hl, r));
  }
  return unite(line, ticks);
}

void Robot::place(double x, double y, double theta) {
  x_ = x;
  y_ = y;
  th_ = theta;
}

void Robot::step(int16_t left, int16_t right, double dt) {
  const int16_t cmd[2] = {left, right};
  const double R[2] = {body_.radius_left, body_.radius_right};
  const double g[2] = {body_.gain_left, body_.gain_right};
  const double k = body_.top_speed / (400.0 * 16.0);  // rad/s per command unit
  double d[2];
  for (int w = 0; w < 2; ++w) {
    const double target = blocked ? 0.0 : k * g[w] * cmd[w];
    const double dw = (target - w_[w]) * (1.0 - std::exp(-dt / body_.tau));
    const double dphi = (w_[w] + 0.5 * dw) * dt;
    w_[w] += dw;
    phi_[w] += dphi;
    d[w] = R[w] * dphi;
  }
  const double s = 0.5 * (d[0] + d[1]);
  const double dth = (d[1] - d[0]) / (2.0 * body_.half_wheelbase);
  const double u = 0.5 * dth;
  const double chord = std::fabs(u) < 1e-9 ? s : s * std::sin(u) / u;
  x_ += chord * std::cos(th_ + u);
  y_ += chord * std::sin(th_ + u);
  th_ += dth;
}

int32_t Robot::counts_left() const {
  return static_cast<int32_t>(std::floor(body_.counts_per_rev * phi_[0] / (2 * PI) + phase_[0]));
}

int32_t Robot::counts_right() const {
  return static_cast<int32_t>(std::floor(body_.counts_per_rev * phi_[1] / (2 * PI) + phase_[1]));
}

double Robot::edge_age(int w, double max_age) const {
  const double pos = body_.counts_per_rev * phi_[w] / (2 * PI) + phase_[w];
  double frac = pos - std::floor(pos);
  const double rate = w_[w] * body_.counts_per_rev / (2 * PI);
  if (rate < 0) frac = 1.0 - frac;
  if (rate == 0) return max_age;
  return std::min(frac / std::fabs(rate), max_age);
}

void Robot::sensors(uint16_t out[5]) const {
  const double c = std::cos(th_), s = std::sin(th_);
  for (int j = 0; j < 5; ++j) {
    const double px = x_ + SENSOR_FORWARD_MM * c - SENSOR_Y_MM[j] * s;
    const double py = y_ + SENSOR_FORWARD_MM * s + SENSOR_Y_MM[j] * c;
    const double v = 1000.0 * track_.coverage(px, py, FOOTPRINT_MM);
    out[j] = static_cast<uint16_t>(std::lround(v));
  }
}

void Rig::send(const odocal::Message& m) {
  const std::vector<uint8_t> f = frame_bytes(m);
  fw.receive(f.data(), f.size(), now_ms);
}

void Rig::step() {
  odocal::Inputs in;
  in.now_ms = now_ms;
  in.now_us = now_ms * 1000u;
  in.counts_left = bot.counts_left();
  in.counts_right = bot.counts_right();
  for (int w = 0; w < 2; ++w)
    in.edge_age_us[w] = static_cast<uint32_t>(std::lround(bot.edge_age(w, 0.01) * 1e6));
  bot.sensors(in.sensors);
  in.button_a = button;
  in.battery_mv = battery_mv;
  fw.control(in, &last);
  history.push_back(last);
  bot.step(last.motor_left, last.motor_right, 0.005);
  bot.step(last.motor_left, last.motor_right, 0.005);
  now_ms += odocal::CONTROL_PERIOD_MS;
}

int Rig::run_until_idle(uint32_t max_ms) {
  int n = 0;
  const uint32_t end = now_ms + max_ms;
  do {
    step();
    ++n;
  } while (fw.state() != odocal::ST_IDLE && static_cast<int32_t>(now_ms - end) < 0);
  return n;
}

}  // namespace plant
