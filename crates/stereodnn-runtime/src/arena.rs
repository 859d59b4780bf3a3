//! A liveness-based arena for the workspace's activations.
//!
//! Every buffer of one inference is a *role*: a layout (a [`VolumeShape`], or a flat run of
//! floats) live from the step that first writes it to the step that last reads it, both included.
//! Roles whose live steps do not meet share one *slot*, a buffer as long as the longest of them.
//! The assignment is planned once per input size ([`ArenaPlan::new`]) and the slots are then
//! reused frame after frame, so a stream of frames allocates nothing after the first.
//!
//! When a slot passes to another role its buffer is laid out anew ([`Volume::relayout`]): the new
//! layout's border and padded channels are zeroed, its interior is left stale. So the first use of
//! every volume role must overwrite its whole interior (true of every kernel's output); what a role
//! held is gone once its slot has served another.

use stereodnn_kernels::volume::{Volume, VolumeShape};

/// What a role holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Layout {
    /// A volume of this shape.
    Volume(VolumeShape),
    /// This many floats, used as a plain slice (the front of the slot's buffer).
    Flat(usize),
}

impl Layout {
    fn floats(self) -> usize {
        match self {
            Layout::Volume(s) => s.stored_len(),
            Layout::Flat(n) => n,
        }
    }
}

/// A role: its layout and its live steps `first ..= last`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Role {
    pub layout: Layout,
    pub first: usize,
    pub last: usize,
}

/// Which slot each role uses, and each slot's length in floats.
#[derive(Clone, Debug)]
pub(crate) struct ArenaPlan {
    roles: Vec<Role>,
    slot_of: Vec<usize>,
    slot_len: Vec<usize>,
}

impl ArenaPlan {
    /// Assign `roles` to slots: largest first, each into the shortest slot none of whose roles
    /// is live at any of its steps, or a new slot (the greedy "by size" plan of inference
    /// runtimes' arenas). Largest first means a slot never has to grow.
    pub fn new(roles: Vec<Role>) -> ArenaPlan {
        let mut order: Vec<usize> = (0..roles.len()).collect();
        order.sort_by_key(|&r| (std::cmp::Reverse(roles[r].layout.floats()), roles[r].first, r));
        let mut slot_of = vec![usize::MAX; roles.len()];
        let mut slot_len: Vec<usize> = Vec::new();
        let mut slot_roles: Vec<Vec<usize>> = Vec::new();
        for r in order {
            let meets = |other: &usize| {
                let (a, b) = (roles[r], roles[*other]);
                a.first <= b.last && b.first <= a.last
            };
            let free = (0..slot_len.len())
                .filter(|&s| !slot_roles[s].iter().any(meets))
                .min_by_key(|&s| (slot_len[s], s));
            let s = free.unwrap_or_else(|| {
                slot_len.push(roles[r].layout.floats());
                slot_roles.push(Vec::new());
                slot_len.len() - 1
            });
            slot_roles[s].push(r);
            slot_of[r] = s;
        }
        ArenaPlan { roles, slot_of, slot_len }
    }

    /// Floats of all slots together.
    pub fn floats(&self) -> usize {
        self.slot_len.iter().sum()
    }
}

/// The slots of an [`ArenaPlan`], and which role each is laid out for.
pub(crate) struct Arena {
    plan: ArenaPlan,
    slots: Vec<Volume>,
    laid_for: Vec<Option<usize>>,
    /// The step the caller is at ([`Arena::at`]): debug builds check every role it fetches is
    /// live then, which makes the plan's steps a checked contract.
    step: usize,
}

impl Arena {
    /// Allocate the plan's slots (zeroed; untouched pages cost no memory until used).
    pub fn new(plan: ArenaPlan) -> Arena {
        let scalar = VolumeShape { d: 1, h: 1, w: 1, c: 1, cs: 1, pad_d: 0, pad_hw: 0 };
        let slots = plan.slot_len.iter().map(|&n| Volume::zeros_with_len(scalar, n)).collect();
        let laid_for = vec![None; plan.slot_len.len()];
        Arena { plan, slots, laid_for, step: 0 }
    }

    /// Enter step `step` of the plan.
    pub fn at(&mut self, step: usize) {
        self.step = step;
    }

    /// Bytes of all slots.
    pub fn bytes(&self) -> usize {
        self.slots.iter().map(Volume::bytes).sum()
    }

    /// The volumes of `roles` (pairwise live together, so in distinct slots), each slot laid
    /// out for its role if it last served another. A [`Layout::Flat`] role's volume is its slot
    /// as it stands: use the front of [`Volume::data_mut`].
    ///
    /// Panics if two of the roles share a slot (a plan that does not match the steps).
    pub fn get<const N: usize>(&mut self, roles: [usize; N]) -> [&mut Volume; N] {
        let slots = roles.map(|r| self.plan.slot_of[r]);
        for (&r, &s) in roles.iter().zip(&slots) {
            let Role { first, last, .. } = self.plan.roles[r];
            debug_assert!(
                (first..=last).contains(&self.step),
                "arena: role {r} (live at steps {first}..={last}) used at step {}",
                self.step
            );
            if self.laid_for[s] != Some(r) {
                if let Layout::Volume(shape) = self.plan.roles[r].layout {
                    self.slots[s].relayout(shape);
                }
                self.laid_for[s] = Some(r);
            }
        }
        self.slots.get_disjoint_mut(slots).expect("arena: roles used together share a slot")
    }

    /// The volume of one role ([`Arena::get`]).
    pub fn one(&mut self, role: usize) -> &mut Volume {
        let [v] = self.get([role]);
        v
    }

    /// The floats of a [`Layout::Flat`] role.
    pub fn flat(&mut self, role: usize) -> &mut [f32] {
        let Layout::Flat(n) = self.plan.roles[role].layout else { panic!("arena: role {role} is a volume") };
        &mut self.one(role).data_mut()[..n]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vol(d: usize) -> Layout {
        Layout::Volume(VolumeShape { d, h: 2, w: 3, c: 4, cs: 4, pad_d: 1, pad_hw: 1 })
    }

    #[test]
    fn roles_share_slots_only_when_their_steps_do_not_meet() {
        // A chain a → b → c → d of equal size needs two slots; a small role fits in a big slot.
        let roles = vec![
            Role { layout: vol(4), first: 0, last: 1 },
            Role { layout: vol(4), first: 1, last: 2 },
            Role { layout: vol(4), first: 2, last: 3 },
            Role { layout: Layout::Flat(10), first: 3, last: 4 },
            Role { layout: vol(1), first: 4, last: 4 },
        ];
        let plan = ArenaPlan::new(roles.clone());
        for (i, a) in roles.iter().enumerate() {
            for (j, b) in roles.iter().enumerate().skip(i + 1) {
                if a.first <= b.last && b.first <= a.last {
                    assert_ne!(plan.slot_of[i], plan.slot_of[j], "roles {i} and {j} meet");
                }
            }
        }
        assert_eq!(plan.slot_len.len(), 2);
        assert_eq!(plan.floats(), 2 * vol(4).floats());
        let mut arena = Arena::new(plan);
        arena.at(1);
        let [a, b] = arena.get([0, 1]);
        a.data_mut().fill(5.0);
        assert_eq!(b.shape().d, 4);
        // Role 2 takes role 0's slot: laid out anew, its border zero again.
        arena.at(2);
        let c = arena.one(2);
        let border = c.offset(-1, -1, -1);
        assert_eq!(c.data()[border], 0.0);
        arena.at(3);
        arena.flat(3).fill(1.0);
    }

    #[test]
    #[cfg(debug_assertions)]
    #[should_panic(expected = "used at step")]
    fn a_role_used_outside_its_steps_is_caught() {
        let mut arena = Arena::new(ArenaPlan::new(vec![Role { layout: vol(1), first: 2, last: 3 }]));
        arena.at(4);
        arena.one(0);
    }
}
