// Build-time configuration: the 3pi+ edition and the firmware's control constants.
//
// Select the edition with -DODOCAL_EDITION=0 (Standard, 30:1 MP, default), 1 (Turtle, 75:1 LP)
// or 2 (Hyper, 15:1 HPCB: motors and encoders flipped): `make -C firmware EDITION=1`. In the
// Arduino IDE, change the default below (a #define in the .ino does not reach src/).
#ifndef ODOCAL_CONFIG_H
#define ODOCAL_CONFIG_H

#include <stdint.h>

#ifndef ODOCAL_EDITION
#define ODOCAL_EDITION 0
#endif

#define ODOCAL_FIRMWARE_VERSION "0.1.0"

// The OLED status display (about 1.8 KB of flash): 0 off (default), 1 on (`make -C firmware
// DISPLAY=1`). Since the pose-target procedure the image with the display exceeds the 26 KB
// flash budget (by 1.3 KB with the transitions), so it is off unless asked for
// (docs/firmware.md).
#ifndef ODOCAL_DISPLAY
#define ODOCAL_DISPLAY 0
#endif

#if ODOCAL_EDITION == 0
// 12 counts per motor revolution x (31/16)(33/14)(35/13)(34/14) = 358.331
#define ODOCAL_COUNTS_PER_REV_MILLI 358331L
#define ODOCAL_TOP_SPEED_MM_S 1500.0f
#define ODOCAL_FLIP_MOTORS 0
#elif ODOCAL_EDITION == 1
// 12 x 75.81 = 909.72
#define ODOCAL_COUNTS_PER_REV_MILLI 909720L
#define ODOCAL_TOP_SPEED_MM_S 400.0f
#define ODOCAL_FLIP_MOTORS 0
#elif ODOCAL_EDITION == 2
// 12 x 15.25 = 183.0 (gear ratio uncertain: measure and set with ParamsSet)
#define ODOCAL_COUNTS_PER_REV_MILLI 183000L
#define ODOCAL_TOP_SPEED_MM_S 4000.0f
#define ODOCAL_FLIP_MOTORS 1
#else
#error "ODOCAL_EDITION must be 0 (standard), 1 (turtle) or 2 (hyper)"
#endif

namespace odocal {

// Control constants: the defaults of simswarm.firmware.FirmwareConfig (and of the scenario's
// [motion] and [sensors] tables), so the simulated and the real robot behave alike.
const uint16_t CONTROL_PERIOD_MS = 10;

const float TURN_SPEED_MM_S = 40.0f;
const float ACCEL_LIMIT_MM_S2 = 200.0f;
const float LINE_KP = 4.0f, LINE_KI = 0.5f, LINE_KD = 0.05f;
const float WHEEL_KP = 0.8f, WHEEL_KI = 8.0f, WHEEL_KD = 0.0f;
const float TOP_SPEED_MM_S = ODOCAL_TOP_SPEED_MM_S;
// Line position from the inner sensors DN2..DN4 at these lateral positions, tenths of a mm, left
// positive (estimates: the scenario default 9.5 mm; measure on a robot). Readings and thresholds
// are in calibrated units (0..1000).
#define ODOCAL_INNER_Y_TENTH_MM {95, 0, -95}
const int16_t LINE_FLOOR = 50;   // readings below weigh nothing in the centroid
const int16_t LINE_SEEN = 200;   // the line is seen when an inner sensor reads above this
// Ticks: rising edge of DN1/DN5 through TICK_RISE; re-armed at or below TICK_FALL.
const int16_t TICK_RISE = 500;
const int16_t TICK_FALL = 400;
// Wheel speeds from encoder edge timestamps, then a light low-pass.
const float SPEED_FILTER = 0.7f;
const float HEADING_KP = 4.0f;
const float CROSS_TRACK_K = 0.05f;
const float TURN_TOLERANCE_RAD = 0.002f;
const float TURN_COAST_S = 0.03f;  // a turn ends early by the yaw rate times this (braking)
const float LEG_TOLERANCE_MM = 0.3f;
const float SETTLE_SPEED_MM_S = 2.0f;
const uint8_t SETTLE_STEPS = 3;
const float CROSSING_WINDOW_MM = 40.0f;
// UMBmark from the pose target (procedure 3; schemas/serial_messages.py says why these numbers,
// from the station's default geometry): leg 1 is driven at TARGET_SPEED_MM_S from
// TARGET_SLOW_FROM_MM of progress to its end while the start fix is recorded; the search after
// the square stops when every sensor has seen TARGET_LINES lines, or gives up (target_not_found)
// after SEARCH_MAX_MM. Squares shorter than TARGET_MIN_SIDE_MM are refused (bad argument).
const float TARGET_SPEED_MM_S = 30.0f;
const float TARGET_SLOW_FROM_MM = 180.0f;
const uint16_t TARGET_MIN_SIDE_MM = 490;
const uint8_t TARGET_LINES = 3;
const float SEARCH_MAX_MM = 750.0f;
const uint8_t TARGET_MAX_LINE = 15;  // the highest line index a Crossing carries
const uint16_t LINE_LOST_MS = 500;
const int16_t MOTOR_MAX = 400;
// Abort a run (reason power) when the battery stays below this for BATTERY_LOW_MS.
const uint16_t BATTERY_MIN_MV = 3500;
const uint16_t BATTERY_LOW_MS = 1000;
// Button A: a press shorter than this starts a waiting run on release; holding it longer while
// idle calibrates the line sensors (hardware glue).
const uint16_t BUTTON_DEBOUNCE_MS = 30;
const uint16_t BUTTON_LONG_MS = 1000;

}  // namespace odocal

#endif
