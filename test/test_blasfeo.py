"""Which BLASFEO fatrop runs on, and the installer that swaps in the AVX2 build."""

import shutil

import pytest

from uav_landing.nmpc import blasfeo

CPUINFO = "processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: fpu sse2 avx avx2 fma bmi2\n"


@pytest.fixture()
def fake_casadi(tmp_path):
    """A directory laid out like casadi's: the versioned library and its loader name."""
    real = blasfeo.original_path()
    shutil.copy(real, tmp_path / real.name)
    shutil.copy(real, tmp_path / "libblasfeo.so.0")
    return tmp_path


def test_cpu_flags_are_read_from_cpuinfo():
    flags = blasfeo.cpu_flags(CPUINFO)
    assert {"avx2", "fma"} <= flags
    assert blasfeo.cpu_supports(flags) == (blasfeo.platform_machine() in ("x86_64", "AMD64"))
    assert not blasfeo.cpu_supports(flags - {"fma"})
    assert blasfeo.cpu_flags("no flags line") == set()


def test_fatrop_runs_on_the_avx2_build_where_the_cpu_has_it():
    # make venv installs it; without AVX2 and FMA casadi's own portable build must stay
    features = blasfeo.features(blasfeo.loaded_path())
    if blasfeo.cpu_supports():
        assert features == "AVX2 FMA"
        assert blasfeo.sha256(blasfeo.loaded_path()) == blasfeo.SHA256
    else:
        assert features == "generic"
    assert blasfeo.features(blasfeo.original_path()) == "generic"  # casadi's build is kept


def test_a_cpu_without_avx2_keeps_casadis_build(fake_casadi):
    before = blasfeo.sha256(fake_casadi / "libblasfeo.so.0")
    said = blasfeo.install(fake_casadi, flags={"sse2", "avx"})
    assert "lacks" in said
    assert blasfeo.sha256(fake_casadi / "libblasfeo.so.0") == before


def test_only_the_pinned_library_is_ever_installed(fake_casadi, tmp_path_factory):
    impostor = tmp_path_factory.mktemp("src") / "libblasfeo.so"
    impostor.write_bytes(b"\x7fELF not the pinned build")
    before = blasfeo.sha256(fake_casadi / "libblasfeo.so.0")
    with pytest.raises(blasfeo.BlasfeoError, match="sha256"):
        blasfeo.install(fake_casadi, source=impostor, flags={"avx2", "fma"})
    assert blasfeo.sha256(fake_casadi / "libblasfeo.so.0") == before


def test_install_replaces_only_the_loader_name_and_restore_brings_casadis_back(fake_casadi, tmp_path_factory,
                                                                               monkeypatch):
    source = tmp_path_factory.mktemp("src") / "libblasfeo.so"
    source.write_bytes(b"\x7fELF stand-in for the AVX2 build")
    monkeypatch.setattr(blasfeo, "SHA256", blasfeo.sha256(source))
    original = blasfeo.original_path(fake_casadi)
    original_sha = blasfeo.sha256(original)
    blasfeo.install(fake_casadi, source=source, flags={"avx2", "fma"})
    assert blasfeo.sha256(fake_casadi / "libblasfeo.so.0") == blasfeo.sha256(source)
    assert blasfeo.sha256(original) == original_sha  # the versioned name still holds casadi's
    assert "already" in blasfeo.install(fake_casadi, source=source, flags={"avx2", "fma"})
    blasfeo.restore(fake_casadi)
    assert blasfeo.sha256(fake_casadi / "libblasfeo.so.0") == original_sha
    assert sorted(p.name for p in fake_casadi.iterdir()) == sorted([original.name, "libblasfeo.so.0"])


def test_without_casadis_versioned_build_nothing_is_replaced(tmp_path, tmp_path_factory, monkeypatch):
    (tmp_path / "libblasfeo.so.0").write_bytes(b"only copy")
    source = tmp_path_factory.mktemp("src") / "libblasfeo.so"
    source.write_bytes(b"\x7fELF stand-in")
    monkeypatch.setattr(blasfeo, "SHA256", blasfeo.sha256(source))
    with pytest.raises(blasfeo.BlasfeoError, match="would be lost"):
        blasfeo.install(tmp_path, source=source, flags={"avx2", "fma"})
    assert (tmp_path / "libblasfeo.so.0").read_bytes() == b"only copy"


def test_a_venv_carried_to_a_cpu_without_avx2_gets_casadis_build_back(fake_casadi, tmp_path_factory, monkeypatch):
    source = tmp_path_factory.mktemp("src") / "libblasfeo.so"
    source.write_bytes(b"\x7fELF stand-in for the AVX2 build")
    monkeypatch.setattr(blasfeo, "SHA256", blasfeo.sha256(source))
    original_sha = blasfeo.sha256(blasfeo.original_path(fake_casadi))
    blasfeo.install(fake_casadi, source=source, flags={"avx2", "fma"})
    said = blasfeo.install(fake_casadi, flags={"sse2", "avx"})  # no download needed to go back
    assert "restored" in said and "lacks" in said
    assert blasfeo.sha256(fake_casadi / "libblasfeo.so.0") == original_sha
