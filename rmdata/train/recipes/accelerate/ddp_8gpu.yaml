# Data parallel over the GPUs of one machine (each holds the whole model: LoRA, or a model that fits with its
# optimizer state). For fewer GPUs set num_processes (2, 4, ...): the recipe's global batch stays, the gradient
# accumulation grows.
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
mixed_precision: bf16
num_machines: 1
num_processes: 8
machine_rank: 0
gpu_ids: all
rdzv_backend: static
same_network: true
use_cpu: false
