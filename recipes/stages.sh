# Shared by the AVSR recipes (source it after setting RUNS, THREADS and the SPK array):
#   run_all 'CMD1' 'CMD2' ...   run stages side by side; fails if any fails (a bare `wait` would not)
#   train NAME ARGS...          one resumable `navir avsr train` stage, its output in $RUNS/NAME.out and
#                               its command in $RUNS/stages.log (which ship reads into the model cards)
#   ship NAME STAGE...          `navir avsr ship` the last stage's checkpoint as NAME, with the logs and
#                               commands of every stage it depends on and the recipe line in $RECIPE

run_all() {
    local pids=() p
    for c in "$@"; do eval "$c" & pids+=($!); done
    for p in "${pids[@]}"; do wait "$p"; done
}

train() {
    local name=$1; shift
    local cmd=(navir avsr train --out "$RUNS/$name" --threads "$THREADS" --no-progress --resume "${SPK[@]}" "$@")
    echo "[$(date +%T)] $name: ${cmd[*]}" | tee -a "$RUNS/stages.log"
    "${cmd[@]}" >> "$RUNS/$name.out" 2>&1
    echo "[$(date +%T)] $name: done" | tee -a "$RUNS/stages.log"
}

ship() {
    local name=$1; shift
    local logs=() cmds=()
    for s in "$@"; do
        logs+=(--log "$RUNS/$s/log.jsonl")
        cmds+=(--command "$(grep " $s: navir" "$RUNS/stages.log" | tail -n 1 | sed 's/^\[[^]]*\] [^:]*: //')")
    done
    navir avsr ship "$RUNS/${*: -1}/last.pt" "$name" "${logs[@]}" "${cmds[@]}" --recipe "$RECIPE"
}
