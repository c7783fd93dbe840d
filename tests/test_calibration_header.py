"""calibration.h: per-DUT names, double and float arrays, the format version and the JSON's CRC-32, compiled with gcc."""

import json
import shutil
import subprocess
import zlib

import numpy as np
import pytest

from analysis.deterministic import calibrate
from reports.calibration_file import c_header, c_prefix, calibration_document, write_calibration
from tests.conftest import PROCEDURES
from tests.test_calibration import NO_Z_PLATEAUS, planned_references, synthetic_unit

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler on this machine")


FULL = f"procedure: full\nanalyses: [calibration]\nsteps:\n  - include: {PROCEDURES / 'calibration.yaml'}\n"


@pytest.fixture(scope="module")
def docs(tmp_path_factory):
    """Calibration documents of synthetic units: full calibrations of SN-1 and SN.1, one without z plateaus of SN-2."""
    folder = tmp_path_factory.mktemp("refs")
    full, noz = planned_references(FULL, folder), planned_references(NO_Z_PLATEAUS, folder)
    out = {}
    for seed, (serial, references) in enumerate((("SN-1", full), ("SN.1", full), ("SN-2", noz))):
        steps, _ = synthetic_unit(np.random.default_rng(seed), references)
        out[serial] = calibration_document(calibrate(steps), serial, f"run-{seed}", "test")
    return out


def compile_and_run(tmp_path, headers, body):
    src = tmp_path / "t.c"
    src.write_text("#include <stdio.h>\n" + "".join(f'#include "{h}"\n' for h in headers) + f"int main(void) {{\n{body}\nreturn 0;\n}}\n")
    build = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-o", str(tmp_path / "t"), str(src)],
                           capture_output=True, text=True)
    if build.returncode:
        return build
    return subprocess.run([str(tmp_path / "t")], capture_output=True, text=True, check=True)


@needs_gcc
def test_two_duts_in_one_translation_unit_double_and_float(tmp_path, docs):
    docs = [docs["SN-1"], docs["SN-2"]]
    paths = [write_calibration(tmp_path / "out", doc) for doc in docs]
    body = "\n".join(
        f'printf("%.17g %.17g %.9g %.9g %lu %d\\n", {p}_K_G[0][1], {p}_B_A[2], (double){p}_K_A_F[1][1], (double){p}_B_G_F[0], '
        f'(unsigned long){p}_CRC32, {p}_FORMAT_VERSION);\n'
        f'{{ double s = 0; for (int i = 0; i < 3; i++) s += {p}_K_A[0][i] * {p}_K_A_INV[i][0]; printf("%.17g\\n", s); }}'
        for p in ("BENCH_SN_1", "BENCH_SN_2"))
    r = compile_and_run(tmp_path, [h for _, h in paths], body)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split("\n")
    for k, (doc, (json_path, _)) in enumerate(zip(docs, paths)):
        values, identity = lines[2 * k].split(), float(lines[2 * k + 1])
        assert float(values[0]) == doc["gyroscope"]["matrix"][0][1] and float(values[1]) == doc["accelerometer"]["bias"][2]
        assert float(values[2]) == pytest.approx(doc["accelerometer"]["matrix"][1][1], rel=1e-7)
        assert float(values[3]) == pytest.approx(doc["gyroscope"]["bias"][0], rel=1e-7)
        assert int(values[4]) == zlib.crc32(json_path.read_bytes()) and int(values[5]) == 1
        assert identity == pytest.approx(1.0, abs=1e-12)


@needs_gcc
def test_colliding_prefixes_fail_to_compile_instead_of_one_header_being_skipped(tmp_path, docs):
    a, b = docs["SN-1"], docs["SN.1"]
    assert c_prefix("SN-1") == c_prefix("SN.1") == "BENCH_SN_1"
    headers = []
    for name, doc in (("a.h", a), ("b.h", b)):
        (tmp_path / name).write_text(c_header(doc))
        headers.append(tmp_path / name)
    r = compile_and_run(tmp_path, headers, "(void)BENCH_SN_1_K_A;")
    assert r.returncode != 0 and "BENCH_SN_1_K_A" in r.stderr


@needs_gcc
def test_hostile_names_cannot_break_the_header(tmp_path, docs):
    doc = {**docs["SN-1"], "dut": "x */ int evil = 1; /*\n#error", "run_id": "*/\n#error bad"}
    (tmp_path / "h.h").write_text(c_header(doc))
    prefix = c_prefix(doc["dut"])
    assert prefix.startswith("BENCH_X_INT_EVIL") and prefix.replace("_", "").isalnum()
    r = compile_and_run(tmp_path, [tmp_path / "h.h"], f"printf(\"%g\\n\", {prefix}_K_A[0][0]);")
    assert r.returncode == 0, r.stderr


def test_the_header_marks_what_was_not_estimated(docs):
    doc = docs["SN-2"]
    header = c_header(doc)
    assert " * NOT ESTIMATED" in header
    assert " *   gyro z scale factor: BENCH_SN_2_K_G[2][2] = 1 assumed: no rate plateaus about z" in header
    assert "Every parameter was estimated" in c_header(docs["SN-1"])
    assert json.loads(json.dumps(doc)) == doc  # plain JSON: nulls, never NaN
