# The replay bench's second rig: two 7x5 ChArUco boards (35 squares, 24 inner corners each) of
# another dictionary, on the two faces of the reference rig (bench/bench_replay.py).
dictionary: DICT_4X4_50
boards:
  - name: A
    squares: [7, 5]
    square_length: 0.026
    marker_length: 0.019
    first_marker_id: 0            # 17 markers: ids 0..16
  - name: B
    squares: [7, 5]
    square_length: 0.026
    marker_length: 0.019
    first_marker_id: 17           # ids 17..33
coplanar_points:
  board: A
  corner_ids: [7, 9, 21, 19]      # (row, col) (1,1) (1,3) (3,3) (3,1) of the 6x4 corner grid
vanishing_families:
  - {board: A, axis: rows}
  - {board: A, axis: cols}
  - {board: B, axis: rows}
  - {board: B, axis: cols}
