#!/usr/bin/env bash
# Run a command under mpirun with only rank 0 printing; other ranks log to a file, and show its
# tail if they fail (else a failure on rank 1 alone would leave no visible reason).
# The exit status of every rank still counts (mpirun fails if any rank fails), except pytest's
# 5 ("no tests collected"), which is reported and treated as success.
rank="${OMPI_COMM_WORLD_RANK:-${PMI_RANK:-0}}"
if [ "$rank" = "0" ]; then
  "$@"
  rc=$?
else
  mkdir -p .mpi-logs
  log=".mpi-logs/rank${rank}.log"
  "$@" > "$log" 2>&1
  rc=$?
  if [ "$rc" -ne 0 ] && [ "$rc" -ne 5 ]; then
    { echo "---- rank ${rank} failed (exit ${rc}); last lines of ${log}:"; tail -n 60 "$log"; } >&2
  fi
fi
if [ "$rc" -eq 5 ]; then
  echo "rank ${rank}: no tests collected (pytest exit 5); nothing to run under MPI" >&2
  rc=0
fi
exit "$rc"
