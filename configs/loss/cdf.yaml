# The paper's loss: beta · |KDE CDF of squared Mahalanobis distances − χ²₂ CDF| + mean term.
name: cdf
regime: cdf
space: position    # the paper's loss is on position errors
beta: ${model.beta}
grid: paper        # paper (bins even in d², below) | level (confidence levels 1 − exp(−d²/2))
bin_step: 0.01
temperature: 0.005
levels: 100        # grid=level: even confidence levels (those of mean |ΔESV| at 100)
level_width: 0.01  # grid=level: sigmoid width of the smooth empirical CDF
pooling: batch     # batch (all scenes of a batch per step) | scene (per scene, as the originals);
                   # batch kept by the fidelity study over six seeds (docs/fidelity.md, Pooling)
mean_term: l2      # l2 (the paper's equation) | mse (its abstract)
