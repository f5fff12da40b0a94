# Checkerboard of the OpenCV / Bouguet stereo sample: 9x6 inner corners, 30 mm squares.
# Board frame: origin at the first inner corner, x along the 9-corner direction, y along the 6-corner
# direction, z = x cross y (into the board, away from a camera that sees the pattern).
schema_version: 1
name: board-9x6-30mm
pattern: chessboard
inner_corners: [9, 6]       # [columns along board x, rows along board y]
square_m: 0.030
first_square: black         # colour of the outer square diagonal to the first inner corner
backing:
  width_m: 0.36             # backing board edge along board x
  height_m: 0.27            # backing board edge along board y
  pattern_offset_m: [0.06, 0.06]   # first inner corner measured from the backing board's corner, along x and y
