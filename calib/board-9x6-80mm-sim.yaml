# The simulator's calibration board: 9x6 inner corners of 80 mm squares (0.8 x 0.56 m pattern) centred
# on a 1.0 x 0.76 m backing board that the LiDARs see. Frame convention as in board-9x6-30mm.yaml.
schema_version: 1
name: board-9x6-80mm-sim
pattern: chessboard
inner_corners: [9, 6]
square_m: 0.080
first_square: black
backing:
  width_m: 1.00
  height_m: 0.76
  pattern_offset_m: [0.18, 0.18]
