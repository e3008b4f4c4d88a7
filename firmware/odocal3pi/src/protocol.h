// The odocal serial protocol (see schemas/serial_protocol.py, the definition this mirrors).
//
// Frame on the wire: COBS(payload || crc_hi || crc_lo) || 0x00, at most 64 bytes in all.
// payload = MessagePack array [type, seq, field...]; every field an integer or a string (the
// Telemetry sensors are an array of 5 integers). Decoding validates each field against the same
// bounds as the Python msgspec Structs; trailing fields that have a default there may be omitted.
#ifndef ODOCAL_PROTOCOL_H
#define ODOCAL_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

namespace odocal {

const uint8_t PROTOCOL_VERSION = 1;
const uint8_t MAX_FRAME_BYTES = 64;  // whole frame, delimiter included
const uint8_t MAX_BODY_BYTES = MAX_FRAME_BYTES - 1;
const uint8_t MAX_INT_FIELDS = 8;
const uint8_t MAX_TEXT_FIELDS = 2;
const uint8_t MAX_TEXT_CHARS = 12;  // firmware_version (characters); robot ids at most 8
const uint8_t MAX_TEXT = 48;        // bytes: 12 characters of UTF-8 at most
const uint8_t ROBOT_ID_MAX = 8;
const uint8_t N_SENSORS = 5;

enum MsgType {
  T_HELLO_REQ = 1,
  T_PARAMS_GET = 2,
  T_PARAMS_SET = 3,
  T_RUN = 4,
  T_STOP = 5,
  T_SET_ID = 6,
  T_MOVE = 7,
  T_HELLO = 16,
  T_PARAMS = 17,
  T_ACCEPT = 18,
  T_REJECT = 19,
  T_TELEMETRY = 20,
  T_EVENT = 21,
  T_SEGMENT = 22,
  T_RESULT = 23,
  T_ERROR = 24,
  T_ACK = 25,
  T_CROSSING = 26
};

// Indices into Message::v (integer fields in wire order, strings and sensors skipped).
enum { HELLO_REQ_PROTOCOL_VERSION = 0 };
enum { PS_VERSION = 0, PS_RADIUS_LEFT, PS_RADIUS_RIGHT, PS_HALF_WHEELBASE, PS_COUNTS_MILLI };
enum {
  RUN_ID = 0,
  RUN_PROCEDURE,
  RUN_DIRECTION,
  RUN_LAPS,
  RUN_SPEED,
  RUN_SIZE,
  RUN_TELEMETRY_PERIOD,
  RUN_START_ON_BUTTON
};
// Move: a turn on the spot, a straight, a final turn (centidegrees CCW positive, mm)
enum {
  MV_RUN_ID = 0,
  MV_TURN,
  MV_DISTANCE,
  MV_FINAL_TURN,
  MV_SPEED,
  MV_TELEMETRY_PERIOD,
  MV_START_ON_BUTTON
};
enum {
  HELLO_PROTOCOL_VERSION = 0,  // text[0] firmware_version, text[1] robot_id
  HELLO_EDITION,
  HELLO_STATE,
  HELLO_PARAMS_VERSION,
  HELLO_RADIUS_LEFT,
  HELLO_RADIUS_RIGHT,
  HELLO_HALF_WHEELBASE,
  HELLO_COUNTS_MILLI
};
enum { P_REF_SEQ = 0, P_VERSION, P_RADIUS_LEFT, P_RADIUS_RIGHT, P_HALF_WHEELBASE, P_COUNTS_MILLI };
enum { ACCEPT_REF_SEQ = 0, ACCEPT_RUN_ID };
enum { REJECT_REF_SEQ = 0, REJECT_REASON };
enum { TM_T = 0, TM_COUNTS_LEFT, TM_COUNTS_RIGHT, TM_X, TM_Y, TM_THETA };  // + sensors
enum { EV_RUN_ID = 0, EV_KIND, EV_T, EV_COUNTS_LEFT, EV_COUNTS_RIGHT, EV_ARG };
enum { SEG_RUN_ID = 0, SEG_INDEX, SEG_KIND, SEG_DELTA_LEFT, SEG_DELTA_RIGHT, SEG_DURATION };
enum {
  RES_RUN_ID = 0,
  RES_PROCEDURE,
  RES_STATUS,
  RES_N_SEGMENTS,
  RES_X,
  RES_Y,
  RES_THETA,
  RES_DISTANCE
};
enum { ERR_REF_SEQ = 0, ERR_CODE };
enum { ACK_REF_SEQ = 0 };
enum { CR_RUN_ID = 0, CR_FIX, CR_LINE, CR_SENSOR, CR_COUNTS_LEFT, CR_COUNTS_RIGHT };

enum Procedure {
  PROC_CIRCUIT = 0,
  PROC_LINEAR = 1,
  PROC_UMBMARK = 2,
  PROC_UMBMARK_TARGET = 3,
  PROC_TURN_AROUND = 4,
  PROC_MOVE = 5  // a Move message's runs (a Run with procedure 5 is refused: bad argument)
};
enum Direction { DIR_CCW = 0, DIR_CW = 1 };
enum Edition { ED_STANDARD = 0, ED_TURTLE = 1, ED_HYPER = 2 };
enum RobotState { ST_IDLE = 0, ST_RUNNING = 1, ST_WAITING_BUTTON = 2 };
enum RejectReason { RJ_BUSY = 1, RJ_BAD_ARGUMENT = 2, RJ_UNSUPPORTED = 3, RJ_PROTOCOL_VERSION = 4 };
enum EventKind {
  EV_RUN_START = 0,
  EV_TICK = 1,
  EV_SEGMENT_END = 2,
  EV_RUN_END = 3,
  EV_RUN_ABORT = 4,
  EV_WAITING_BUTTON = 5
};
enum AbortReason {
  AB_STOP = 1,
  AB_LINE_LOST = 2,
  AB_TIMEOUT = 3,
  AB_POWER = 4,
  AB_TARGET_NOT_FOUND = 5,
  AB_LINE_END_NOT_FOUND = 6
};
enum Fix { FIX_START = 0, FIX_END = 1 };  // which pose fix a Crossing belongs to
enum SegmentKind { SEG_STRAIGHT = 0, SEG_TURN = 1 };
enum RunStatus { RS_OK = 0, RS_ABORTED = 1 };
enum ErrorCode {
  EC_BAD_FRAME = 1,
  EC_UNKNOWN_TYPE = 2,
  EC_PARAMS_OUT_OF_BOUNDS = 3,
  EC_EEPROM = 4,
  EC_BAD_STATE = 5
};

// Why a frame was dropped: the counters of the Python FrameDecoder.stats, same names.
enum FrameStatus {
  FS_OK = 0,
  FS_OVERSIZE,
  FS_BAD_COBS,
  FS_TRUNCATED,
  FS_BAD_CRC,
  FS_UNKNOWN_TYPE,
  FS_BAD_PAYLOAD,
  FS_COUNT
};
const char* frame_status_name(FrameStatus s);  // "oversize", "bad_cobs", ...

struct Message {
  uint8_t type;
  uint16_t seq;
  int32_t v[MAX_INT_FIELDS];                // uint32 fields are stored bit for bit
  char text[MAX_TEXT_FIELDS][MAX_TEXT + 1];  // NUL-terminated
  uint16_t sensors[N_SENSORS];

  void clear(uint8_t t, uint16_t s);
  uint32_t u(uint8_t i) const { return static_cast<uint32_t>(v[i]); }
};

// Number of integer / text fields of a message type (0 if unknown), and whether it carries the
// sensors array. Fields are in wire order: for Hello the ints are protocol_version, edition, ...
// and the texts firmware_version, robot_id.
bool known_type(uint8_t type);
uint8_t int_field_count(uint8_t type);
uint8_t text_field_count(uint8_t type);

// Payload (MessagePack, no CRC) of a message. Returns its length, 0 if it does not fit `cap`.
size_t encode_payload(const Message& m, uint8_t* out, size_t cap);

// One complete frame, delimiter included, into out[MAX_FRAME_BYTES]. Returns the frame length,
// or 0 if the frame would exceed MAX_FRAME_BYTES (the message is then not sent).
uint8_t encode_frame(const Message& m, uint8_t* out);

// Validate and decode a payload (no CRC). FS_OK, FS_UNKNOWN_TYPE or FS_BAD_PAYLOAD. On
// FS_UNKNOWN_TYPE, m->type is 0 and m->seq is the seq if one could be read (else 0).
FrameStatus decode_payload(const uint8_t* p, size_t len, Message* m);

// Decode one frame body (the bytes before the 0x00 delimiter).
FrameStatus decode_frame(const uint8_t* body, size_t len, Message* m);

// Incremental receiver: feed bytes; complete frames are decoded; bad ones are counted.
// Same rules as the Python FrameDecoder: a body longer than MAX_BODY_BYTES is discarded up to
// the next delimiter and counted once as oversize; empty frames are ignored silently.
class FrameDecoder {
 public:
  FrameDecoder() : len_(0), overflow_(false), frames(0) {
    for (uint8_t i = 0; i < FS_COUNT; ++i) dropped[i] = 0;
  }
  // Feed one byte. Returns true when a (non-empty) frame ended with this byte; *status says
  // whether *m holds a message (FS_OK) or why the frame was dropped.
  bool feed(uint8_t byte, Message* m, FrameStatus* status);
  uint16_t dropped_total() const;

 private:
  uint8_t buf_[MAX_BODY_BYTES];
  uint8_t len_;
  bool overflow_;

 public:
  uint16_t frames;
  uint16_t dropped[FS_COUNT];  // index FrameStatus; [FS_OK] unused
};

}  // namespace odocal

#endif
