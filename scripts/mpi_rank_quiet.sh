#!/usr/bin/env bash
# Run a command under mpirun with only rank 0 printing; other ranks log to a file.
# The exit status of every rank still counts (mpirun fails if any rank fails).
rank="${OMPI_COMM_WORLD_RANK:-${PMI_RANK:-0}}"
if [ "$rank" = "0" ]; then
  exec "$@"
else
  mkdir -p .mpi-logs
  exec "$@" > ".mpi-logs/rank${rank}.log" 2>&1
fi
