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
    clear_after: u32,
    run: u32,
    active: bool,
}

impl Persistence {
    pub fn new(raise_after: usize, clear_after: usize) -> Self {
        Self {
            raise_after: raise_after.clamp(1, u32::MAX as usize) as u32,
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

    /// `run` counts consecutive samples that disagree with the current state.
    #[inline]
    pub fn update(&mut self, above: bool) -> Transition {
        self.update_raising_after(above, self.raise_after as usize)
    }

    /// [`Persistence::update`] with another raise count for this sample (a second
    /// observer raising beside one already raised needs `raise_after` of its own).
    #[inline]
    pub fn update_raising_after(&mut self, above: bool, raise_after: usize) -> Transition {
        if above != self.active {
            self.run += 1;
            let needed = if self.active {
                self.clear_after
            } else {
                raise_after.clamp(1, u32::MAX as usize) as u32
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
