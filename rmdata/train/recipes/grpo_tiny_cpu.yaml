# GRPO that runs on a CPU: a tiny Qwen2.5-VL-shaped checkpoint (rmdata.testing.tiny_qwen builds a random one offline)
# against the real ManiSkill3 simulator, a few steps, to check the loop end to end:
#   python -m rmdata.testing.tiny_qwen runs/tiny_qwen25vl && rmdata train grpo --recipe grpo_tiny_cpu
# A random model never succeeds at a task, so the reward here is the verifiable "format" one (ACTION written,
# parsed, its goal above the table); reward=success is the paper's.
kind: grpo
model: runs/tiny_qwen25vl
output_dir: runs/grpo_tiny
tasks: stack_cube
steps: 4
seeds_per_step: 2
group_size: 2
max_rounds: 2
seed: 100000
reward: format
learning_rate: 1.0e-3
lr_scheduler: constant
warmup_steps: 0
clip: 0.2
beta: 0.0
temperature: 1.0
top_p: 1.0
max_new_tokens: 48
max_batch: 16
workers: 1
image_size: 128
scene_source: points
representation: axis
end_on_parse_error: true
lora: null
bf16: false
use_cpu: true
activation_checkpointing: false
save_steps: 1
save_total_limit: 2
torch_seed: 0
