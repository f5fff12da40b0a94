# calibration board, see docs/calibration.md
schema_version: 1
name: board-7x4-120mm-sim
pattern: chessboard
inner_corners:
- 7
- 4
square_m: 0.12
first_square: black
backing:
  width_m: 1.16
  height_m: 0.8
  pattern_offset_m:
  - 0.22
  - 0.22
