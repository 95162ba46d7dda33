# The paper's GRPO stage (Sec. 3.3 and its training details): Qwen2.5-VL-7B-Instruct after SFT, acting in the
# simulator for several rounds, K rollouts per initial state, reward 1 on task success else 0, advantages
# normalised within each group, the clipped objective, lr 5e-6 with a cosine schedule, one optimisation step per
# batch of rollouts, one model per task (one mixed model for the three put-on tasks: tasks=a,b,c).
# Needs a GPU (bf16; the 7B model, its optimizer state and generation): point model= at the SFT run's final/.
#   rmdata train grpo --recipe grpo_qwen2_5_vl_7b model=runs/sft/final tasks=stack_cube
kind: grpo
model: runs/sft/final
output_dir: runs/grpo
tasks: stack_cube
steps: 100
seeds_per_step: 4
group_size: 8
max_rounds: 15
seed: 100000
reward: success
learning_rate: 5.0e-6
lr_scheduler: cosine
warmup_steps: 0
weight_decay: 0.0
max_grad_norm: 1.0
clip: 0.2
beta: 0.0
temperature: 1.0
top_p: 1.0
max_new_tokens: 1024
max_batch: 32
workers: 1
image_size: 256
scene_source: points
representation: axis
end_on_parse_error: true
lora: null
bf16: auto
use_cpu: false
activation_checkpointing: true
save_steps: 10
save_total_limit: 2
torch_seed: 0
