//! The persistence rule (MODEL.md 6): a detection needs L consecutive samples above the
//! threshold; symmetric for the clear, so one noisy sample neither raises nor clears.

/// What one sample did to a [`Persistence`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    None,
    Raised,
    Cleared,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Persistence {
    raise_after: u32,
    /// Raise count while another observer is raised ([`Persistence::with_second_raise`]).
    raise_beside: u32,
    clear_after: u32,
    run: u32,
    active: bool,
}

impl Persistence {
    pub fn new(raise_after: usize, clear_after: usize) -> Self {
        let raise_after = raise_after.clamp(1, u32::MAX as usize) as u32;
        Self {
            raise_after,
            raise_beside: raise_after,
            clear_after: clear_after.clamp(1, u32::MAX as usize) as u32,
            run: 0,
            active: false,
        }
    }

    pub fn is_active(&self) -> bool {
        self.active
    }

    pub fn reset(&mut self) {
        self.run = 0;
        self.active = false;
    }

    /// The raise count while another observer is raised (a second fault told beside the
    /// first needs its own evidence); without it, the same as alone.
    pub fn with_second_raise(mut self, raise_beside: usize) -> Self {
        self.raise_beside = raise_beside.clamp(1, u32::MAX as usize) as u32;
        self
    }

    /// `run` counts consecutive samples that disagree with the current state.
    #[inline]
    pub fn update(&mut self, above: bool) -> Transition {
        self.update_beside(above, false)
    }

    /// [`Persistence::update`] where `beside_raised` says another observer is raised, so a
    /// raise needs the second count.
    #[inline]
    pub fn update_beside(&mut self, above: bool, beside_raised: bool) -> Transition {
        if above != self.active {
            self.run += 1;
            let needed = match (self.active, beside_raised) {
                (true, _) => self.clear_after,
                (false, false) => self.raise_after,
                (false, true) => self.raise_beside,
            };
            if self.run >= needed {
                self.active = above;
                self.run = 0;
                return if above {
                    Transition::Raised
                } else {
                    Transition::Cleared
                };
            }
        } else {
            self.run = 0;
        }
        Transition::None
    }
}
