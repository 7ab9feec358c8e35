#!/usr/bin/env bash
# Install whatever fem-morph needs and is missing; idempotent, seconds when all is there.
#   Debian packages (system /usr/bin/python3 3.11 with dolfinx 0.5.2, PETSc, gmsh, Open MPI),
#   a venv .venv that sees them (--system-site-packages), the project (editable), pyvista, pytest.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"

debs=(python3-dolfinx-real python3-petsc4py python3-ufl python3-gmsh python3-mpi4py
      python3-scipy python3-matplotlib python3-venv openmpi-bin libopenmpi-dev
      libgl1 libegl1 libgl1-mesa-dri libxrender1 libosmesa6
      libopenblas0-pthread)  # OpenBLAS: MUMPS factorisations ~3x faster than reference BLAS
missing=()
for p in "${debs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "bootstrap: installing Debian packages: ${missing[*]}"
  sudo_=""; [ "$(id -u)" -ne 0 ] && sudo_="sudo"
  $sudo_ apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

venv=.venv
stamp="$venv/.fem-morph-stamp"
want="$(cat pyproject.toml scripts/constraints.txt | sha1sum | cut -c1-40)"
if [ ! -x "$venv/bin/python" ]; then
  echo "bootstrap: creating $venv"
  /usr/bin/python3 -m venv --system-site-packages "$venv"
fi
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "bootstrap: installing fem-morph (editable) with pyvista and pytest into $venv"
  # Debian's numpy (1.24) must stay: petsc4py and dolfinx are built against it.
  "$venv/bin/python" -m pip install -q --disable-pip-version-check \
      -c scripts/constraints.txt --config-settings editable_mode=compat -e ".[dev]"
  echo "$want" > "$stamp"
fi
