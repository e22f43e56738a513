"""feddpr_core.numerics: the fingerprint, the class, and the user's check against results."""
import json

import feddpr_agents  # noqa: F401 -- pins MKL's mode, as every training process does
from feddpr_core import numerics


def test_fingerprint_names_what_decides_the_bits():
    fp = numerics.fingerprint()
    assert fp["cpu"]["vendor"] and fp["torch"] and fp["numpy"] and fp["torch_threads"] == 1
    assert fp["mkl_mode"] == "AUTO,STRICT"          # pinned on import
    assert numerics.numeric_class(fp) == numerics.numeric_class(numerics.fingerprint())
    other = {**fp, "cpu": {**fp["cpu"], "vendor": "OtherVendor"}}
    assert any(d.startswith("vendor") for d in numerics.differences(fp, other))
    assert numerics.differences(fp, {**fp, "native_step": "numpy"}) == []   # same bits
    assert numerics.differences(None, fp) == ["no numeric fingerprint recorded"]


def test_the_users_check_counts_the_runs_by_promise(tmp_path, capsys):
    here = numerics.fingerprint()
    for name, fp, file in (("a", here, "summary.json"), ("b", None, "summary.json"),
                           ("c", {**here, "numpy": "1.0"}, "floor.json")):
        (tmp_path / "runs" / name).mkdir(parents=True)
        (tmp_path / "runs" / name / file).write_text(json.dumps({"numerics": fp}))
    assert numerics.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "3 runs and floors; 1 of this numeric class" in out
    assert "1 of another class and 1 recorded before fingerprints existed" in out
