#!/usr/bin/env bash
# The committed `cpu` study, run from one frozen commit:   bash results/rerun.sh COMMIT [WORK]
#
# Every step is resumable: complete records are reused and a stopped run resumes from its checkpoint, so
# the same command goes on after any stop. The synthetic worlds are the same bytes on every machine
# (stfbench.portable), so it also goes on on another machine; each record names the CPU it ran on.
# The study runs from a git worktree of COMMIT, so what is committed on main meanwhile never changes the
# code of a running study. Records land in this clone's results/runs-next and results/robustness-next
# (moved to results/runs and results/robustness when the study is complete). Table I's runs of seeds 0-2
# are scored on the corrupted tree as each one finishes (`study compare --robustness`), while its
# checkpoint is on this machine: checkpoints are not committed. WORK (default ~/.cache/stfbench-rerun)
# holds the worktree, the checkpoints and log.txt, which ends with STUDY COMPLETE.
#
# To leave it running:  set -m; setsid nohup bash results/rerun.sh COMMIT WORK > /dev/null 2>&1 < /dev/null &
# (`set -m` first: a script's background commands otherwise start with SIGINT ignored, and Python keeps
# it so). To stop it: kill -INT -- -PGID (its process group): each run stops after its current step and
# keeps its checkpoint; the same command resumes.
set -euo pipefail
COMMIT=${1:?usage: bash results/rerun.sh COMMIT [WORK]}
REPO=$(cd "$(dirname "$0")/.." && pwd)
WORK=${2:-${XDG_CACHE_HOME:-$HOME/.cache}/stfbench-rerun}
FULL=$(git -C "$REPO" rev-parse "$COMMIT^{commit}")
TREE=$WORK/tree-${FULL:0:12}
mkdir -p "$WORK/pkgs"
[ -d "$TREE" ] || git -C "$REPO" worktree add --detach "$TREE" "$FULL" > /dev/null
if [ "$(git -C "$TREE" rev-parse HEAD 2> /dev/null)" != "$FULL" ]; then
    echo "rerun: $TREE is not a worktree at $COMMIT; remove it (git worktree prune) and run again" >&2
    exit 2
fi
PY=$REPO/.nox/shared/bin/python
if [ ! -x "$PY" ]; then  # the README's environment (.nox/shared), made as its test command makes it
    python3 -m pip install -q nox
    (cd "$REPO" && python3 -m nox -s env)
fi
ln -sfn "$TREE/methods" "$WORK/pkgs/stfbench_methods"  # the frozen methods/, as the installed package is
export PYTHONPATH=$TREE/src:$WORK/pkgs STFBENCH_PLUGINS=stfbench_methods PYTHONUNBUFFERED=1  # log lines as they happen
RUNS=$REPO/results/runs-next
ROB=$REPO/results/robustness-next
cd "$WORK"  # checkpoints: $WORK/.stfbench/checkpoints
FAILED=()
stfbench() {  # a step that fails (a run that fails every time) is logged, and the next steps still run
    echo "$(date -u +%FT%TZ) stfbench $*"
    "$PY" -m stfbench "$@" --preset cpu --runs "$RUNS" --tables "$WORK/tables" --no-figures || FAILED+=("$1 $2")
}
{
    echo "$(date -u +%FT%TZ) rerun from $FULL on $(uname -m), $("$PY" -c 'from stfbench.records import numpy_simd; print(numpy_simd())')"
    stfbench study compare --seeds 0 1 2 --robustness "$ROB"  # Table I, per weather, plain CE; scored as they end
    stfbench study compare  # seeds 3 and 4
    stfbench study ablation
    stfbench study synlidar
    stfbench study bridge
    stfbench robustness --out "$ROB"  # scores any run whose scoring a stop cut short; the table
    if [ ${#FAILED[@]} -eq 0 ]; then
        echo "$(date -u +%FT%TZ) STUDY COMPLETE"
    else
        echo "$(date -u +%FT%TZ) STUDY INCOMPLETE: ${FAILED[*]} failed (see above); run again after a fix"
    fi
} >> "$WORK/log.txt" 2>&1
[ ${#FAILED[@]} -eq 0 ]
