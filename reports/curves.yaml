# `python -m reports.curves`: learning curves from the runs' logged history (docs/convergence.md).
# Names of groups that are not a row of the tables (the tables' method names are used otherwise).
names:
  dlow_vae: "DLow stage 1 (VAE)"
# Panels of the figure, in order: the metric logged per epoch -> its axis label. val_* come from the
# trainer's validation loss (trainer.val_every), curve_* from the validation protocol (eval.curve.every).
metrics:
  val_loss: "validation loss / its first value"
  curve_acc: "Acc ↑ (validation)"
  curve_fid_tr: "FID_tr ↓ (validation)"
  curve_div_w: "Div_w ↑ (validation)"
  curve_pred_len: "predicted length (validation)"
  curve_len_gap: "|predicted − GT-oracle length| (validation)"   # |curve_len_err| (wat.evaluate: len_err)
# The plateau rule: the curve (the mean over seeds) is smoothed by a running mean over `smooth`
# evaluations; the metric has plateaued at the first evaluated epoch from which every later smoothed
# value (that one included) stays within `tol` of the best smoothed value (`relative`: tol × |best|).
# A method's chosen epochs are the largest plateau epoch of these metrics: the tables' own metrics, Acc
# and Div_w, and how far the predicted length is from the GT-oracle one (|len_err|: the mean own-label
# predicted length against eq. 8 on the GT future then static frames; the validation loss of a CVAE keeps
# creeping down long after they have settled).
plateau:
  curve_acc: {tol: 3.0, better: higher, smooth: 3}
  curve_div_w: {tol: 0.05, better: higher, relative: true, smooth: 3}
  curve_len_gap: {tol: 5.0, better: lower, smooth: 3}
