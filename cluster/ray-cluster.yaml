# `ray up` cluster config for wlplan on machines you already own (Ray's on-prem
# "local" provider: plain SSH, no cloud account). One head, two workers.
#
#   export RAY_USAGE_STATS_ENABLED=0          # on the machine you run `ray up` from
#   ray up cluster/ray-cluster.yaml           # run from the repository root (file_mounts)
#   ray dashboard cluster/ray-cluster.yaml    # forwards HEAD:8265 to 127.0.0.1:8265
#   ray job submit --address http://127.0.0.1:8265 -- \
#       wlplan run '~/wlplan/examples/reference.toml' --out /tmp/out --address auto
#   ray down cluster/ray-cluster.yaml
#
# The job path is quoted so that the head's shell expands ~, to ssh_user's home there,
# where file_mounts put the checkout.
#
# Replace the three addresses, the SSH user and key below. Every machine needs
# python3.11 with its venv module, passwordless SSH for that user, and to reach the
# head's ports 6379 (GCS) and 10000-19999 (workers) and each other's node ports.
# See docs/cluster.md.

cluster_name: wlplan

provider:
  type: local
  head_ip: 10.0.0.10
  worker_ips: [10.0.0.11, 10.0.0.12]

auth:
  ssh_user: wlplan
  ssh_private_key: ~/.ssh/id_ed25519

# Ray's token authentication (the default): `ray up` copies this machine's
# ~/.ray/auth_token to every node, so `ray job submit` from here is accepted.
auth_mode: token

# A fixed set of machines: every worker_ip joins (the local provider's minimum is
# all of them), none is ever added.
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 5

# This checkout, copied to every node (REMOTE: LOCAL; LOCAL relative to where
# `ray up` runs), so nodes run exactly the code the job was written against. REMOTE
# is in ssh_user's home on each node, whatever that user is called.
file_mounts:
  ~/wlplan: .
# Not the git history, nor anything .gitignore lists (out/, data/, caches).
rsync_exclude:
  - "**/.git"
  - "**/.git/**"
rsync_filter:
  - ".gitignore"

setup_commands:
  # Same Ray as the submitting machine (the version this repository is tested with);
  # [default] brings the dashboard and the job-submission server.
  # In a venv: distributions whose system Python is 3.11 (Debian 12) refuse a
  # system-wide pip install (PEP 668). Ray's runner sources ~/.bashrc, so the
  # start commands find `ray` and `wlplan` there.
  - test -x ~/wlplan-venv/bin/python || python3.11 -m venv ~/wlplan-venv
  - grep -q wlplan-venv ~/.bashrc || echo 'source ~/wlplan-venv/bin/activate' >> ~/.bashrc
  - ~/wlplan-venv/bin/python -m pip install --upgrade pip
  - ~/wlplan-venv/bin/python -m pip install "ray[default]==2.61.0"
  # The package from the copied checkout. The CPU index first: a plain PyPI
  # install of the pinned torch pulls the multi-GB CUDA build.
  - >-
    ~/wlplan-venv/bin/python -m pip install --extra-index-url https://download.pytorch.org/whl/cpu
    ~/wlplan
  - ~/wlplan-venv/bin/ray disable-usage-stats
  - grep -q RAY_USAGE_STATS_ENABLED ~/.bashrc || echo 'export RAY_USAGE_STATS_ENABLED=0' >> ~/.bashrc

head_setup_commands: []
worker_setup_commands: []

# Resources are pinned here (the local provider takes them from `ray start`):
# the head offers no CPUs, so no EvaluationWorker lands there and its cores stay
# with the `wlplan run` driver (coordinator, cache) and Ray's own services; each
# worker offers 8 CPUs = 8 one-CPU actors. Set --num-cpus to each machine's
# physical cores (not hyper-threads): an actor's batch is compute-bound, and two
# on one core's hyper-threads gain little. Ray does not pin actors to cores on a
# cluster (docs/cluster.md, Known issues).
head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    RAY_USAGE_STATS_ENABLED=0 ray start --head --port=6379 --num-cpus=0 --num-gpus=0
    --dashboard-host=127.0.0.1 --disable-usage-stats
    --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    RAY_USAGE_STATS_ENABLED=0 ray start --address=$RAY_HEAD_IP:6379 --num-cpus=8 --num-gpus=0
    --disable-usage-stats
