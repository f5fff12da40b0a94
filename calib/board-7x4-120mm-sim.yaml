# The simulator's board for the tiny preset (320x180 cameras): 7x4 inner corners of 120 mm squares
# (0.96 x 0.6 m pattern) centred on a 1.16 x 0.80 m backing board. Frame convention as in board-9x6-30mm.yaml.
schema_version: 1
name: board-7x4-120mm-sim
pattern: chessboard
inner_corners: [7, 4]
square_m: 0.120
first_square: black
backing:
  width_m: 1.16
  height_m: 0.80
  pattern_offset_m: [0.22, 0.22]
