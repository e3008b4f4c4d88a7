// The sketch's main loop: USB serial <-> the firmware core, the control period, the display and
// the line-sensor calibration (see ../odocal3pi.ino). AVR only.
#if defined(__AVR__)

#include <Arduino.h>

#include "config.h"
#include "hw.h"
#include "hw_app.h"
#include "params_store.h"
#include "procedures.h"
#include "protocol.h"

namespace {

class UsbSink : public odocal::FrameSink {
 public:
  void send_frame(const uint8_t* frame, uint8_t len) {
    // While DTR is low nobody listens: the frame is dropped (the host asks again with HelloReq).
    if (Serial.dtr()) Serial.write(frame, len);
  }
};

odocal::hw::AvrEeprom eeprom;
UsbSink sink;
odocal::Robot robot(eeprom, sink);
odocal::hw::LineCalibration line_cal;
uint32_t next_control_ms;
uint32_t next_battery_ms;
uint16_t battery = odocal::BATTERY_UNKNOWN;
bool calibrated_stored;

#if ODOCAL_DISPLAY
char line_buf[22];

char* put_str(char* p, const char* s) {
  while (*s) *p++ = *s++;
  return p;
}

// A decimal number, with a point before the last `decimals` digits: (16210, 3) -> "16.210".
char* put_num(char* p, int32_t v, uint8_t decimals, bool is_unsigned = false) {
  uint32_t u = static_cast<uint32_t>(v);
  if (v < 0 && !is_unsigned) {
    *p++ = '-';
    u = 0u - u;
  }
  char tmp[11];
  uint8_t n = 0;
  do {
    tmp[n++] = static_cast<char>('0' + u % 10);
    u /= 10;
  } while (u || n <= decimals);
  while (n) {
    if (n == decimals) *p++ = '.';
    *p++ = tmp[--n];
  }
  return p;
}

void show(uint8_t row, char* end) {
  *end = 0;
  odocal::hw::display_line(row, line_buf);
}

void show_status(const char* note) {
  const odocal::Params& p = robot.params();
  static const char editions[] = "STH";
  char* e = put_str(line_buf, "odocal " ODOCAL_FIRMWARE_VERSION " ");
  *e++ = editions[ODOCAL_EDITION];
  show(0, e);
  show(1, put_str(put_str(line_buf, "id "), robot.robot_id()));
  const uint8_t st = robot.state();
  e = put_str(line_buf, st == odocal::ST_IDLE      ? "idle"
                        : st == odocal::ST_RUNNING ? "running "
                                                   : "press A ");
  if (st != odocal::ST_IDLE) e = put_num(e, static_cast<int32_t>(robot.run_id()), 0, true);
  show(2, e);
  e = put_num(put_str(line_buf, "R "), p.radius_left_um, 3);
  show(3, put_num(put_str(e, " "), p.radius_right_um, 3));
  e = put_num(put_str(line_buf, "L "), p.half_wheelbase_um, 3);
  show(4, put_num(put_str(e, " v"), static_cast<int32_t>(p.version), 0));
  show(5, put_num(put_str(line_buf, "C "), p.counts_milli, 3));
  show(7, put_str(line_buf, note));
}
#else
void show_status(const char*) {}
#endif

void read_sensors(uint16_t calibrated[5]) {
  uint16_t raw[5];
  odocal::hw::line_read_raw(raw);
  odocal::hw::line_calibrated(line_cal, raw, calibrated);
}

// Sweep left and right over the line (encoder-timed, about +-60 degrees), recording the
// extreme raw readings of each sensor. Blocking (about 2 s): serial input waits in USB.
bool calibrate_line_sensors() {
#if ODOCAL_EDITION == 1
  const int16_t speed = 120;
#elif ODOCAL_EDITION == 2
  const int16_t speed = 30;
#else
  const int16_t speed = 60;
#endif
  // wheel travel of a 60 degree turn: (pi / 3) L, in counts of 2 pi R / C with nominal R, L
  const int32_t n60 = static_cast<int32_t>(
      (3.14159f / 3.0f) * 42.7f / (6.28318f * 16.0f / (ODOCAL_COUNTS_PER_REV_MILLI / 1000.0f)));
  odocal::hw::LineCalibration cal;
  for (uint8_t j = 0; j < 5; ++j) {
    cal.lo[j] = 0xFFFF;
    cal.hi[j] = 0;
  }
  int32_t l0, r0;
  uint32_t t_us, age[2];
  odocal::hw::encoders_read(&l0, &r0, &t_us, age);
  const int32_t targets[3] = {n60, -n60, 0};  // right-wheel counts relative to the start
  for (uint8_t phase = 0; phase < 3; ++phase) {
    const uint32_t t_end = millis() + 3000;
    for (;;) {
      int32_t l, r;
      odocal::hw::encoders_read(&l, &r, &t_us, age);
      const int32_t pos = ((r - r0) - (l - l0)) / 2;  // + when turned left (ccw)
      const int32_t err = targets[phase] - pos;
      if ((phase == 1 ? err >= 0 : err <= 0) || static_cast<int32_t>(millis() - t_end) > 0) break;
      const int16_t s = err > 0 ? speed : static_cast<int16_t>(-speed);
      odocal::hw::motors_set(static_cast<int16_t>(-s), s);
      uint16_t raw[5];
      odocal::hw::line_read_raw(raw);
      for (uint8_t j = 0; j < 5; ++j) {
        if (raw[j] < cal.lo[j]) cal.lo[j] = raw[j];
        if (raw[j] > cal.hi[j]) cal.hi[j] = raw[j];
      }
    }
    odocal::hw::motors_set(0, 0);
    delay(100);
  }
  for (uint8_t j = 0; j < 5; ++j)
    if (cal.hi[j] < cal.lo[j] + 200) return false;  // this sensor never saw both white and ink
  line_cal = cal;
  odocal::hw::line_calibration_store(cal);
  return true;
}

}  // namespace

namespace odocal {
namespace app {

void setup() {
  odocal::hw::motors_init();
  odocal::hw::motors_set(0, 0);
  odocal::hw::encoders_init();
  odocal::hw::line_init();
  odocal::hw::led_yellow(false);
  calibrated_stored = odocal::hw::line_calibration_load(&line_cal);
  if (!calibrated_stored) odocal::hw::line_default_calibration(&line_cal);
  Serial.begin(115200);  // the baud rate is ignored by USB CDC
#if ODOCAL_DISPLAY
  odocal::hw::display_init();
#endif
  int32_t l, r;
  uint32_t t_us, age[2];
  odocal::hw::encoders_read(&l, &r, &t_us, age);
  const uint32_t now = millis();
  robot.boot(now, l, r);
  next_control_ms = now;
  next_battery_ms = now;
}

void loop() {
  uint8_t buf[32];
  uint8_t k = 0;
  while (k < sizeof(buf)) {
    const int c = Serial.read();
    if (c < 0) break;
    buf[k++] = static_cast<uint8_t>(c);
  }
  if (k) robot.receive(buf, k, millis());

  const uint32_t now = millis();
  if (static_cast<int32_t>(now - next_control_ms) >= 0) {
    // fixed period; if the loop fell far behind (a display refresh), do not try to catch up
    next_control_ms += odocal::CONTROL_PERIOD_MS;
    if (static_cast<int32_t>(now - next_control_ms) > 5 * odocal::CONTROL_PERIOD_MS)
      next_control_ms = now + odocal::CONTROL_PERIOD_MS;
    if (static_cast<int32_t>(now - next_battery_ms) >= 0) {
      next_battery_ms = now + 100;
      battery = odocal::hw::battery_mv();
    }
    odocal::Inputs in;
    in.now_ms = now;
    odocal::hw::encoders_read(&in.counts_left, &in.counts_right, &in.now_us, in.edge_age_us);
    read_sensors(in.sensors);
    in.button_a = odocal::hw::button_a_pressed();
    in.battery_mv = battery;
    odocal::Outputs out;
    robot.control(in, &out);
    odocal::hw::motors_set(out.motor_left, out.motor_right);
    odocal::hw::led_yellow(robot.state() == odocal::ST_RUNNING);
  }

  if (robot.take_calibrate_request()) {
    show_status("calibrating...");
    const bool ok = calibrate_line_sensors();
    show_status(ok ? "line sensors calibrated" : "calibration failed");
    next_control_ms = millis();
  } else if (robot.take_display_dirty()) {
    show_status(calibrated_stored ? "" : "hold A: calibrate");
  }
}

}  // namespace app
}  // namespace odocal

#endif  // __AVR__
