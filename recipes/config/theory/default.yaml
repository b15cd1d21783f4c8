# Domain theories (the paper's Fig. 3c): one tanh MLP per action with 12 hidden units,
# trained on `sizes` examples per action (nine sizes, log-spaced, 5 to 8192, both ends).
sizes: [5, 13, 32, 80, 202, 510, 1286, 3243, 8192]
hidden: 12
steps: 10000         # fixed budget of Adam steps (cosine schedule), the same for every size
batch_size: 1024     # transitions per action per step (all of them below that)
lr: 0.01
priors: [0.01, 0.1, 1.0, 3.0]   # Gaussian weight prior (penalty prior / n per example), one chosen per size
folds: 5                       # ... by 5-fold cross-validation on that size's own training examples
selection_steps: 2000          # Adam steps of the cross-validation fits (all folds and priors at once)
selection_batch_size: 128
held_out_per_action: 2000   # 10,000 held-out transitions
seed: 0
dir: ${oc.env:EBNN_CACHE,${oc.env:HOME}/.cache/ebnn_rl}/theories
task: null         # the task the theory was trained on (transfer: another task's); null: the run's own
