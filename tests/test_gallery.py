"""The quick gallery's statements hold for the cheap samples (the "holds" column as assertions)."""

import pytest

pytest.importorskip("dolfinx")

from compare.gallery import Gallery  # noqa: E402

pytestmark = pytest.mark.fem


@pytest.mark.parametrize("sample", ["fig4", "fig5a", "fig7", "fig9"])
def test_quick_gallery_statements_hold(sample):
    s = getattr(Gallery(quick=True), sample)()
    assert s.statements, "no statement was checked"
    solvers = {st["solver"] for st in s.statements}
    assert solvers == {"glsm", "fem"}  # both solvers on the cheap samples
    bad = [st for st in s.statements if st["holds"] != "yes"]
    assert not bad, bad
    assert len(s.images) >= 2
