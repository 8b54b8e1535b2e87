//! Polyak (exponential moving average) target-network update.

use burn::module::{ModuleMapper, ModuleVisitor, Param};

use crate::{Module, Tensor};

/// Collects a module's float parameters in visiting order, flattened and detached.
struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().inner();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

/// Blends the collected online parameters into the target's, in the same visiting order.
struct Blend {
    online: std::vec::IntoIter<Tensor<1>>,
    tau: f64,
    index: usize,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let online = self.online.next().unwrap_or_else(|| {
            panic!("polyak_update: the target has more parameters than the online module")
        });
        let index = self.index;
        self.index += 1;
        let tau = self.tau;
        param.map(|target| {
            let dims = target.dims();
            assert_eq!(
                online.dims()[0],
                dims.iter().product::<usize>(),
                "polyak_update: parameter #{index} has shape {dims:?} in the target but a different \
                 size in the online module"
            );
            let require_grad = target.is_require_grad();
            let was_autodiff = target.is_autodiff();
            // On the inner backend: the blend is not part of any graph and pays no autodiff dispatch.
            let blended = target.inner().mul_scalar(1.0 - tau) + online.reshape(dims).mul_scalar(tau);
            let blended = if was_autodiff {
                Tensor::from_inner(blended)
            } else {
                blended
            };
            if require_grad {
                blended.require_grad()
            } else {
                blended
            }
        })
    }
}

/// `target <- tau * online + (1 - tau) * target` for every float parameter, matched by position (the
/// two modules must have the same structure, e.g. `target` made by `online.clone().no_grad()` or by
/// the same config). Returns the updated target; `online` is only read. Each parameter keeps its id,
/// device and `require_grad` setting, and the result carries no autodiff graph.
///
/// `tau = 1` copies the online weights (hard update); `tau = 0` leaves the target as it is.
///
/// # Panics
/// If the modules differ in number or sizes of parameters (a programming error, not a data error).
pub fn polyak_update<M: Module>(target: M, online: &M, tau: f64) -> M {
    let mut collect = Collect(Vec::new());
    online.visit(&mut collect);
    let count = collect.0.len();
    let mut blend = Blend {
        online: collect.0.into_iter(),
        tau,
        index: 0,
    };
    let target = target.map(&mut blend);
    assert!(
        blend.online.next().is_none(),
        "polyak_update: the online module has more parameters ({count}) than the target ({})",
        blend.index
    );
    target
}

/// A target network for `online`: a copy of its current parameters that records no gradients
/// (`online.clone().no_grad()`, after forcing `online`'s lazy initialisation so that `no_grad` cannot
/// reach the online module through a shared initialiser; see [`init_params`](crate::init_params)).
pub fn target_network<M: Module>(online: &M) -> M {
    crate::init_params(online.clone()).no_grad()
}
