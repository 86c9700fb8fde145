"""The OBJ reader on the real Delft city mesh and on hand-written files."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.errors import InputError
from tests.conftest import shared_path
from workers.io.obj import read_obj


def test_delft_city_mesh():
    m = read_obj(shared_path("data/realworld/testarea.obj"))
    assert m.vertices.shape == (14_760, 3) and m.faces.shape == (28_619, 3)
    assert len(m.names) == 570 and m.objects.min() == 0 and m.objects.max() < 570
    ext = m.vertices.max(axis=0) - m.vertices.min(axis=0)
    assert np.allclose(ext, [524.4, 327.6, 14.0], atol=0.1)


def test_polygons_are_fanned_and_indices_resolved(tmp_path):
    p = tmp_path / "q.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\no a\nf 1/1/1 2/2/2 3/3/3 4/4/4\no b\nf -4 -3 -1\n")
    m = read_obj(p)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 3]]
    assert m.objects.tolist() == [0, 0, 1] and m.names == ["a", "b"]


@pytest.mark.parametrize("text", ["v 0 0\nf 1 2 3\n", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "v 0 0 x\n"])
def test_bad_files_are_refused(tmp_path, text):
    p = tmp_path / "bad.obj"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        read_obj(p)
    assert e.value.code == "invalid_obj"
