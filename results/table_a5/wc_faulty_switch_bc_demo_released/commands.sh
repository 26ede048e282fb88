# WC Faulty Switch, BC demo: the released code at four of the sweep's draws, our runs of two of them again, and all
# their checkpoints on the six validation sets of ../wc_faulty_switch_validation_sets/. 2026-12-25, AMD EPYC family 25,
# 2 cores, beside the sweep's two jobs; from the checkout, the released code set up as ../released_code/README.md says.

# the released demonstrations (save_expert_demos.py, run in the released venv from $RELEASED_ROOT/allenact, one core):
#   PYTHONPATH=$PWD:$PWD/projects/advisor python projects/advisor/minigrid_and_pd_scripts/save_expert_demos.py bc \
#       -b projects/advisor/minigrid_and_pd_experiments/ -o projects/advisor/minigrid_data/minigrid_demos \
#       --env_name AskForHelpSimpleCrossing
for d in "2 0.00010009746270561354" "4 0.0003490162420887714" "7 0.001897661575797455" "9 0.009841627810516364"; do
    set -- $d
    results/table_a5/released_code/run_released.sh pure_offpolicy AskForHelpSimpleCrossing $2 none none 1 1000000 \
        ../runs/released/wc_faulty_switch_bc_demo_draw$1_seed1
done
# draw 7's last checkpoint again, on all 1000 of the released test tasks
SKIP_TRAIN=1 NUM_TEST_TASKS=1000 results/table_a5/released_code/run_released.sh pure_offpolicy AskForHelpSimpleCrossing \
    0.001897661575797455 none none 1 1000000 ../runs/released/wc_faulty_switch_bc_demo_draw7_seed1

# the sweep's own runs of draws 2 and 4 (its seeds and its dataset; they repeat its evaluations exactly)
D=../runs/sweeps/other_minigrid/runs/demos/wc_faulty_switch-n1000000-seed0-239d8ff7.npz
advisor-grid-train --task wc_faulty_switch --method bc_demo --lr 0.00010009746270561354 --seed 1126677120 --demos $D \
    --total-steps 1000000 --eval-every 250000 --eval-episodes 200 --torch-threads 1 --progress false \
    --out-dir ../runs/bc_demo_check --name wc_faulty_switch-bc_demo-draw2
advisor-grid-train --task wc_faulty_switch --method bc_demo --lr 0.0003490162420887714 --seed 1490201206 --demos $D \
    --total-steps 1000000 --eval-every 250000 --eval-episodes 200 --torch-threads 1 --progress false \
    --out-dir ../runs/bc_demo_check --name wc_faulty_switch-bc_demo-draw4

# every checkpoint on the six validation sets
python results/table_a5/wc_faulty_switch_bc_demo_released/evaluate.py ../runs/bc_demo_check/eval_sets.csv \
    ../runs/bc_demo_check/wc_faulty_switch-bc_demo-draw2/checkpoints/final.pt \
    --ours ../runs/bc_demo_check/wc_faulty_switch-bc_demo-draw{2,4}/checkpoints/final.pt \
    --released $(find ../runs/released/wc_faulty_switch_bc_demo_draw{2,4,7,9}_seed1/checkpoints -name '*.pt' | sort)
