#!/bin/bash
# usage: pair.sh MODE [T] [RTOL]  -> runs without and with the flag, appends to results.jsonl
cd "$(dirname "$0")"
export EQX_ON_ERROR=nan
env -u XLA_FLAGS python bisect.py "$@" 2>>err.log | tee -a results.jsonl
XLA_FLAGS=--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000 python bisect.py "$@" 2>>err.log | tee -a results.jsonl
