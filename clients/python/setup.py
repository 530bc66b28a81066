"""Builds biped._core with the project's CMake build (the target biped_python) and puts it in
the package: pyproject.toml names this as its build. The CMake project is the repository's
root, two folders up; only the core and the module are configured (no tests, benchmarks or
service)."""
import os
import pathlib
import re
import subprocess
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def version():
    text = (ROOT / "CMakeLists.txt").read_text()
    return re.search(r"project\(\w+ VERSION ([0-9.]+)", text).group(1)


class CMakeBuild(build_ext):
    def build_extension(self, ext):
        if not (ROOT / "core" / "CMakeLists.txt").exists():
            raise RuntimeError(f"biped builds from the repository: no core/ in {ROOT}")
        build = pathlib.Path(self.build_temp).resolve() / "cmake"
        out = pathlib.Path(self.get_ext_fullpath(ext.name)).resolve().parent
        args = [f"-DPython_EXECUTABLE={sys.executable}", "-DCMAKE_BUILD_TYPE=Release",
                "-DBIPED_BUILD_PYTHON=ON", "-DBIPED_BUILD_TESTS=OFF", "-DBIPED_BUILD_BENCH=OFF",
                "-DBIPED_BUILD_SERVICE=OFF"]
        try:
            import pybind11
            args.append(f"-Dpybind11_DIR={pybind11.get_cmake_dir()}")
        except ImportError:
            pass  # a system pybind11 (Debian's pybind11-dev) is found by CMake itself
        subprocess.run(["cmake", "-S", str(ROOT), "-B", str(build), *args], check=True)
        jobs = os.environ.get("CMAKE_BUILD_PARALLEL_LEVEL", "2")
        subprocess.run(["cmake", "--build", str(build), "--target", "biped_python", "-j", jobs], check=True)
        built = build / "clients" / "python" / "package" / "biped"
        module = next(built.glob("_core*.so"), None) or next(built.glob("_core*.pyd"))
        out.mkdir(parents=True, exist_ok=True)
        self.copy_file(str(module), str(out / module.name))


setup(version=version(), ext_modules=[Extension("biped._core", sources=[])], cmdclass={"build_ext": CMakeBuild})
