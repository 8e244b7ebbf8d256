"""The fields file is a function of the tissue alone: free slots read the same however large
the arrays that held them were (capacities grow at chunk boundaries, which a resumed run
places elsewhere)."""

import numpy as np

from jaxtissue.io import read_fields, write_fields


def _frame(t, free, junk):
    """Two live cells (a triangle and a square) on 5 live vertices, then ``free`` free cell
    slots and free vertex slots filled with ``junk``."""
    alive = np.r_[np.ones(2, bool), np.zeros(free, bool)]
    vertices = np.r_[[[0.0, 0.0], [1, 0], [1, 1], [0, 1], [2, 0]], np.full((free, 2), junk)]
    rings = np.full((2 + free, 4 + free), int(junk))
    rings[0, :3] = [0, 1, 4]
    rings[1, :4] = [0, 1, 2, 3]
    cell = np.r_[[1.0, 2.0], np.full(free, junk)]
    return dict(t=t, alive=alive, mother=np.r_[[-1, -1], np.full(free, -1)],
                sides=np.r_[[3, 4], np.full(free, int(junk))], area=cell, x=cell,
                centroid=np.c_[cell, cell], vertices=vertices,
                vertex_alive=np.r_[np.ones(5, bool), np.zeros(free, bool)], rings=rings,
                T_total=1.0, T_drift=0.0, t1_events=0, divisions=0)


def test_free_slots_are_written_alike_whatever_they_held(tmp_path):
    # The same two frames, held once in arrays grown at the first frame (free slots zero) and
    # once grown only at the second (the first frame padded on writing).
    early = [_frame(0.0, 3, 0.0), _frame(1.0, 3, 7.0)]
    late = [_frame(0.0, 0, 0.0), _frame(1.0, 3, 0.0)]
    a = read_fields(write_fields(tmp_path / "a.nc", early))
    b = read_fields(write_fields(tmp_path / "b.nc", late))
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert np.isnan(a["vertices"].values[:, 5:]).all()
    assert (a["rings"].values[:, 0, 3:] == -1).all() and (a["rings"].values[:, 2:] == -1).all()
    np.testing.assert_array_equal(a["rings"].values[1, 1, :4], [0, 1, 2, 3])
    np.testing.assert_array_equal(a["vertices"].values[1, 4], [2, 0])


def test_stacked_frames_pad_to_the_run_s_largest_slots_and_give_back_each_frame(tmp_path):
    from jaxtissue.frames import Frames

    frames = [_frame(0.0, 0, 0.0), _frame(1.0, 3, 7.0)]
    stacked = Frames.stack(frames)
    assert len(stacked) == 2 and stacked.x.shape == (2, 5) and stacked.rings.shape == (2, 5, 7)
    np.testing.assert_array_equal(stacked.t, [0.0, 1.0])
    # The early frame is padded with values that read as no cell, the late one kept as given.
    assert not stacked.alive[0, 2:].any() and (stacked.mother[0, 2:] == -1).all()
    assert np.isnan(stacked.x[0, 2:]).all() and (stacked.rings[0, :, 4:] == -1).all()
    for i, f in enumerate(frames):
        got = stacked[i]
        for name, value in f.items():
            value = np.asarray(value)
            np.testing.assert_array_equal(got[name][tuple(slice(0, n) for n in value.shape)],
                                          value, err_msg=name)
    np.testing.assert_array_equal(stacked[1:].x, stacked.x[1:])
    # The Dataset of the stacked frames is the file's.
    on_file = read_fields(write_fields(tmp_path / "f.nc", frames))
    in_memory = stacked.to_xarray()
    for name in on_file.data_vars:
        np.testing.assert_array_equal(in_memory[name].values, on_file[name].values,
                                      err_msg=name)


def test_a_run_s_status_names_the_first_non_finite_live_cell_and_ignores_free_slots():
    from jaxtissue.coupled.run import _status
    from jaxtissue.frames import Frames
    from jaxtissue.results import NONFINITE, SUCCESS

    frames = [_frame(t, 2, 0.0) for t in (0.0, 1.0, 2.0)]
    for f in frames:
        f["x"] = np.r_[f["x"][:2], np.nan, np.inf]
    assert int(_status(Frames.stack(frames)).code) == SUCCESS      # NaN only in free slots
    frames[1]["x"] = frames[1]["x"].copy()
    frames[1]["x"][1] = np.nan
    frames[2]["vertices"] = frames[2]["vertices"].copy()
    frames[2]["vertices"][0] = np.inf                               # a corner of both cells
    status = _status(Frames.stack(frames))
    assert (int(status.code), float(status.t), int(status.cell)) == (NONFINITE, 1.0, 1)
    assert "t = 1 in cell 1" in str(status.error())
